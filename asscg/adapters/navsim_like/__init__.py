"""``navsim_like``: a one-shot, NAVSIM-v1.1-style benchmark built from expert rollouts of the nuplan_like suite.

Modules, one job each: ``scene`` (the frozen scene record), ``generate`` (snapshots of expert rollouts),
``store`` (Parquet shards + versioned manifests), ``camera`` (OpenCV pinhole rendering), ``simulate``
(10 Hz resampling, batch LQR tracker, kinematic bicycle), ``pdms`` (the PDM score), ``planners``
(PDM-Closed, constant velocity), ``models`` / ``train_branch`` (fast and slow branches), ``adapter``
(the one-shot benchmark and fast-slow adapter), ``options`` (the typed ``benchmark.options``), ``suite`` (the
``SuiteFactory``: the gate is trained and evaluated by the core pipeline), ``cli`` (``asscg navsim-like ...``).
"""

NAVSIM_LIKE_VERSION = "nv-2"
"""Bump when the scene format or snapshot sampling changes; manifests carry it with the nuplan_like version.
nv-2: 10 snapshots per rollout (t0 = 1 .. 10 s) and the logged-expert at-fault filter."""
