"""The core one-shot path: SFT labels on single-frame episodes, GRPO on PDMS - lambda * 1[SLOW]."""

import numpy as np

from asscg.adapters.navsim_like.gate import SceneSample, _arrays
from asscg.core.train.sft import label_mask


def test_single_frame_episode_keeps_its_label():
    s = SceneSample("a", np.zeros((3, 4), np.float32), np.zeros(5, np.float32), 50.0, 80.0)
    ep = _arrays(s, 1)
    assert label_mask(ep).tolist() == [True]
    assert ep.terminal == 0.8 and ep.potentials.tolist() == [0.0, 0.0]


import pytest


@pytest.mark.slow  # SL + two GRPO rounds (about 15 s on an idle core)
def test_rl_gate_learns_slow_where_it_helps(tmp_path):
    rng = np.random.default_rng(0)
    samples = []
    for i in range(40):  # the cue says whether slow helps
        helps = i % 2 == 0
        cues = np.zeros(32, np.float32)  # [fast trajectory (24, through the gate's MLP), ego status (8)]
        cues[3] = 1.0 if helps else -1.0
        samples.append(SceneSample(f"s{i}", rng.normal(size=(3, 4)).astype(np.float32), cues, 60.0,
                                   90.0 if helps else 40.0))
    from asscg.adapters.navsim_like.gate import train_gate_rl, train_gate_sl
    from asscg.core.tasks import load_gate
    import torch
    from asscg.core.gate_io import GateBatch

    sl = train_gate_sl(samples, tmp_path, epochs=30)
    rl = train_gate_rl(samples, tmp_path, sl, lambda_slow=0.01, rounds=2, epochs=4)
    model, _ = load_gate(rl)
    with torch.no_grad():
        logits, _ = model(GateBatch.from_episodes([_arrays(s, 0) for s in samples]))
    pred = logits[:, 0].argmax(-1).numpy()
    want = np.array([int(s.slow > s.fast) for s in samples])
    assert (pred == want).mean() > 0.9
