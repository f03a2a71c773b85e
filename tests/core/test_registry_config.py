from dataclasses import dataclass, field

import pytest

from asscg.core.config import ConfigError, from_dict, load_config, parse_overrides
from asscg.core.pipeline import PipelineConfig
from asscg.core.registry import BENCHMARKS, POLICIES, Registry, RegistryError


def test_registry_duplicate_and_unknown():
    reg: Registry = Registry("widgets", "widget")
    reg.add("a", int)
    reg.add("a", int)  # idempotent for the same object
    with pytest.raises(RegistryError, match="already registered"):
        reg.add("a", float)
    with pytest.raises(RegistryError, match="unknown widget 'b'; known: a"):
        reg.get("b")


def test_registry_dotted_and_file_specs(tmp_path):
    reg: Registry = Registry("widgets", "widget")
    assert reg.get("collections:OrderedDict").__name__ == "OrderedDict"
    plugin = tmp_path / "my_plugin.py"
    plugin.write_text("class Thing:\n    name = 'thing'\n")
    assert reg.get(f"{plugin}:Thing").name == "thing"
    with pytest.raises(RegistryError, match="has no attribute"):
        reg.get("collections:Nope")
    with pytest.raises(RegistryError, match="does not exist"):
        reg.get(f"{tmp_path}/missing.py:X")


def test_builtin_and_plugin_names():
    assert {"always", "never", "every_k", "difficulty", "uncertainty"} <= set(POLICIES.names())
    assert "synthetic" in BENCHMARKS.names()  # alias from configs/plugins.yaml (out-of-tree plug-in)
    with pytest.raises(RegistryError, match="known:.*synthetic"):
        BENCHMARKS.get("no_such_benchmark")


@dataclass
class Inner:
    x: float = 1.0
    n: int = 2


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    name: str = "a"
    tags: tuple[int, ...] = (1,)


def test_strict_loading_and_overrides():
    cfg = from_dict(Outer, {"inner": {"x": 3, "n": 4}, "tags": [1, 2]})
    assert cfg.inner.x == 3.0 and isinstance(cfg.inner.x, float) and cfg.tags == (1, 2)
    with pytest.raises(ConfigError, match=r"unknown config key 'inner.y'; valid keys of inner: x, n"):
        from_dict(Outer, {"inner": {"y": 1}})
    with pytest.raises(ConfigError, match=r"'inner.n' expects int"):
        from_dict(Outer, {"inner": {"n": "many"}})
    # a bare scalar for a list field is named, not split into characters (tags=abc used to read ('a', 'b', 'c'))
    with pytest.raises(ConfigError, match=r"field 'tags' expects a list, e\.g\. tags=\[0,1,2\], got 'abc'"):
        from_dict(Outer, {"tags": "abc"})
    assert parse_overrides(["inner.x=1e-3", "tags=[3]", "name=b"]) == {"inner": {"x": 0.001}, "tags": [3], "name": "b"}
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["oops"])


def test_pipeline_config_validation(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("rl: {lambda_call: -0.1}\n")
    with pytest.raises(ConfigError, match="lambda_call"):
        load_config(PipelineConfig, path)
    with pytest.raises(ConfigError, match="unknown config key 'gate.width'"):
        load_config(PipelineConfig, None, ["gate.width=3"])
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(PipelineConfig, tmp_path / "missing.yaml")
