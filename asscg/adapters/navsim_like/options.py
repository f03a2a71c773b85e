"""``benchmark.options`` of the navsim_like suite: which scenes, how the two branches are trained, where files go.

A light module (no torch, no OpenCV): the registry and the CLI import it to validate a config. The gate's own
settings are the core's (``gate``, ``sft``, ``rl``, ``collect``, ``train``, ``eval`` of a pipeline config; the
presets are ``configs/navsim_like/{quick,full}.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass

#: First rollout seed of each generated split (seeds ``seed0 .. seed0 + n - 1`` per scenario type): the splits
#: never share a rollout.
SEED0 = {"navtest": 32000, "navtrain": 30000, "navval": 31000}
#: 10 snapshots 1 s apart per 15 s rollout (t0 = 1 .. 10 s).
DEFAULT_T0_FRAMES = tuple(range(10, 101, 10))
#: A snapshot keeps 1.5 s of history before t0 and 5 s after it; t0 outside this window is not in a rollout.
T0_RANGE = (10, 100)
HEADS = ("mlp", "diffusion")
BRANCHES = ("fast", "slow")
#: Kinds of slow branch: "vit", the larger end-to-end ViT over the history frames (the fast branch's kind);
#: "perceive_plan", a learned BEV perception head over stitched cameras + PDM-Closed on what it perceived
#: (``perception.py``).
SLOW_KINDS = ("vit", "perceive_plan")


@dataclass(frozen=True)
class NavsimLikeOptions:
    """The navsim_like suite's typed options (``benchmark.options.<field>``).

    Attributes:
        train_seeds, val_seeds, test_seeds: rollouts per scenario type of navtrain (the branches' training
            split), navval (the gate's training split: scenes the branches never saw) and navtest.
        t0_frames: snapshot frames of every navtrain and navtest rollout (10 Hz frames; 10 = 1 s).
        val_t0_frames: snapshot frames of every navval rollout. Snapshots of one rollout are 1 s apart and share
            their outcome, so the gate learns from the number of distinct rollouts far more than from the number
            of scenes: the full preset takes fewer snapshots of more rollouts.
        types: scenario types to generate (None = the 14 nuplan_like types); a tiny instance takes one.
        fast_epochs, slow_epochs: imitation epochs of the fast and the slow branch on navtrain.
        head: trajectory head of both branches ("mlp" or "diffusion", docs/navsim_like.md); a perceive-and-plan
            slow branch has none (its trajectory is PDM-Closed's).
        slow_kind: the slow branch's kind (``SLOW_KINDS``).
        batch_size: branch training batch size.
        navhard_fraction: navhard = this fraction of navtest on which PDM-Closed scores lowest.
        consistency_cue: the gate also reads the fast plan's consistency (one more fast pass; off: it did not help).
        scene_root: the scene store (None = ``$ASSCG_NAVSIM_SCENES``, else ``~/.cache/asscg/navsim_like/scenes``).
            A store holds one version of each split: keep presets with different splits in different stores.
        branches_dir: where the two branches are trained and read (None = ``OUT/branches`` of the run).
        workers: processes that generate scenes.
    """

    train_seeds: int = 6
    val_seeds: int = 2
    test_seeds: int = 2
    t0_frames: tuple[int, ...] = DEFAULT_T0_FRAMES
    val_t0_frames: tuple[int, ...] = DEFAULT_T0_FRAMES
    types: tuple[str, ...] | None = None
    fast_epochs: int = 30
    slow_epochs: int = 30
    head: str = "mlp"
    slow_kind: str = "vit"
    batch_size: int = 32
    navhard_fraction: float = 0.33
    consistency_cue: bool = False
    scene_root: str | None = None
    branches_dir: str | None = None
    workers: int = 2

    def __post_init__(self):
        def bad(name: str, why: str):
            raise ValueError(f"benchmark.options.{name} {why}, got {getattr(self, name)!r}")

        for name in ("train_seeds", "val_seeds", "test_seeds", "fast_epochs", "slow_epochs", "batch_size", "workers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                bad(name, "must be an integer >= 1")
        lo, hi = T0_RANGE
        for name in ("t0_frames", "val_t0_frames"):
            frames = getattr(self, name)
            if not frames or len(set(frames)) != len(frames) or any(
                    isinstance(t, bool) or not isinstance(t, int) or not lo <= t <= hi for t in frames):
                bad(name, f"must list distinct integer frames in [{lo}, {hi}]")
        if self.head not in HEADS:
            bad("head", f"must be one of {', '.join(HEADS)}")
        if self.slow_kind not in SLOW_KINDS:
            bad("slow_kind", f"must be one of {', '.join(SLOW_KINDS)}")
        if not 0.0 < self.navhard_fraction <= 1.0:
            bad("navhard_fraction", "must lie in (0, 1]")
        if self.types is not None:
            from asscg.adapters.nuplan_like.world import SCENARIO_TYPES  # only here: it loads highway-env

            unknown = [t for t in self.types if t not in SCENARIO_TYPES]
            if not self.types or unknown or len(set(self.types)) != len(self.types):
                bad("types", f"must list distinct nuplan_like scenario types ({', '.join(SCENARIO_TYPES)})")
