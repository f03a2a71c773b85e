"""The committed closed-loop gates (configs/nuplan_like/weights/gate, issue 15) evaluate beside always-Query on any
scene set by the command the docs give, under the config they were trained with."""

import json
from pathlib import Path

import pytest
import torch

from asscg.cli import run
from asscg.core.protocols import Scenario

REPO = Path(__file__).resolve().parents[3]
GATE = REPO / "configs" / "nuplan_like" / "weights" / "gate"


@pytest.fixture
def keep_torch_threads():
    """The CLI sets this process's torch threads to 1; later tests in the same worker compare against child
    processes that run with the default count, and thread counts change float sums."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def test_committed_gates_evaluate_beside_always_query(tmp_path, keep_torch_threads):
    from asscg.adapters.nuplan_like.manifests import write_manifest

    manifest = write_manifest(tmp_path / "one.json", "one", [Scenario("behind_long_vehicle/20000",
                                                                      "behind_long_vehicle", 20000, "one")])
    out = tmp_path / "e"
    assert run(["eval", "--benchmark", "nuplan_like", "--manifest", str(manifest), "--policy", "always",
                "--learned", "sft_grpo", "--planner", "", "--models", str(GATE), "--out", str(out),
                "--executor", "serial"]) == 0
    rows = {r["policy"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    assert set(rows) == {"always", "sft_grpo"}
    gate = rows["sft_grpo"]
    assert gate["seeds"] == [0, 1, 2] and gate["learned"] and gate["n_scenes"] == 1
    assert rows["always"]["query_rate"] == 1.0 and 0.0 < gate["query_rate"] < 0.5
    assert 0.0 <= gate["score"] <= 100.0
