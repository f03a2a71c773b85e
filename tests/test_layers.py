"""The layering the architecture promises (docs/architecture.md), checked on the source: the core and the CLI
import no adapter and name no benchmark; capabilities are declared, never probed."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "asscg"
LAYERED = sorted((ROOT / "core").rglob("*.py")) + [ROOT / "cli.py"]
BUILTIN_NAMES = {"nuplan_like", "navsim_like", "synthetic"}


def _tree(path: Path) -> ast.AST:
    return ast.parse(path.read_text(), str(path))


@pytest.mark.parametrize("path", LAYERED, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_adapter_imports_and_no_benchmark_comparisons(path):
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.ImportFrom):
            module = ("." * node.level) + (node.module or "")
            assert "adapters" not in module.split("."), f"{path}:{node.lineno} imports {module}"
        elif isinstance(node, ast.Import):
            assert not any("asscg.adapters" in a.name for a in node.names), f"{path}:{node.lineno}"
        elif isinstance(node, ast.Compare):
            for c in [node.left, *node.comparators]:
                if isinstance(c, ast.Constant) and c.value in BUILTIN_NAMES:
                    raise AssertionError(f"{path}:{node.lineno} compares with the benchmark name {c.value!r}")


@pytest.mark.parametrize("path", sorted(ROOT.rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_capability_probing(path):
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr"):
            args = node.args
            if len(args) >= 2 and isinstance(args[1], ast.Constant):
                assert args[1].value not in ("kind", "privileged_state", "fork", "save_episode", "planner_adapter",
                                             "scenarios", "cues", "guidance_dim"), \
                    f"{path}:{node.lineno} probes {args[1].value!r} (declare it in the contract)"
