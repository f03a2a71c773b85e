"""The package works without the ``llm`` extra: importing the CLI, the nuplan_like adapter and the language
planner's modules pulls none of its packages, and ``asscg serve-slow`` then says which extra to install."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = """
import sys
BLOCKED = ("openai", "transformers", "tokenizers", "fastapi", "uvicorn")
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"No module named {name!r} (blocked: the llm extra is not installed)")
        return None
sys.meta_path.insert(0, Block())
"""


def _run(code: str, home) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK + code], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "HOME": str(home),
                                            "MPLCONFIGDIR": str(home)})


def test_package_imports_without_the_llm_extra_and_serve_slow_names_it(tmp_path):
    out = _run("""
import asscg.cli, asscg.llm.backends, asscg.llm.server, asscg.llm.local_lm
import asscg.adapters.nuplan_like.fastslow.adapter
import asscg.adapters.nuplan_like.llm.planner, asscg.adapters.nuplan_like.llm.distill
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
assert not loaded, loaded
code = asscg.cli.run(["serve-slow", "--port", "1"])
print("exit", code)
""", tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "exit 2" in out.stdout
    assert "serve-slow needs the llm extra (pip install 'asscg[llm]')" in out.stderr
