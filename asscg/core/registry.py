"""One small registry per plug-in kind.

Entries are registered by decorator (``@POLICIES.register("always")``) and looked up by name. A name that is
not registered may also be

* a dotted path ``package.module:attr`` (or ``package.module.attr``), imported on demand;
* a file path ``path/to/file.py:attr``, loaded on demand (for plug-ins kept outside any package);
* an alias listed in a plug-ins file (YAML mapping ``kind -> {name: spec}``): ``configs/plugins.yaml`` of the
  working directory (else that of the repository asscg was installed from), plus the files named by the
  ``ASSCG_PLUGINS`` environment variable (``os.pathsep``-separated; their aliases win). Relative ``file.py``
  paths in a plug-ins file are read from that file's folder, so aliases work from any working directory.

Built-in entries live in modules that are imported lazily on the first lookup, so heavy adapters cost nothing
until they are used.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Any, Callable, Generic, Iterable, TypeVar

import yaml

T = TypeVar("T")

PLUGINS_ENV = "ASSCG_PLUGINS"
DEFAULT_PLUGINS_FILE = Path("configs") / "plugins.yaml"
_REPO_PLUGINS_FILE = Path(__file__).resolve().parents[2] / DEFAULT_PLUGINS_FILE


def plugins_files() -> list[Path]:
    """The plug-ins files in force, later ones winning: the project's, then those of ``ASSCG_PLUGINS``."""
    files = [DEFAULT_PLUGINS_FILE if DEFAULT_PLUGINS_FILE.is_file() else _REPO_PLUGINS_FILE]
    for item in os.environ.get(PLUGINS_ENV, "").split(os.pathsep):
        if item:
            path = Path(item)
            if not path.is_file():
                raise RegistryError(f"plug-ins file {path} (from ${PLUGINS_ENV}) does not exist")
            files.append(path)
    return files


class RegistryError(KeyError):
    """Unknown name, duplicate registration or a plug-in spec that cannot be imported."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


def import_spec(spec: str) -> Any:
    """Import ``module:attr``, ``module.attr`` or ``file.py:attr`` and return the attribute."""
    if ":" in spec:
        target, attr = spec.rsplit(":", 1)
    elif "." in spec:
        target, attr = spec.rsplit(".", 1)
    else:
        raise RegistryError(f"plug-in spec {spec!r} is neither 'module:attr' nor 'file.py:attr'")
    try:
        if target.endswith(".py"):
            path = Path(target).resolve()
            if not path.is_file():
                raise RegistryError(f"plug-in file {target!r} does not exist (from spec {spec!r})")
            mod_name = f"asscg_plugin_{path.stem}_{abs(hash(str(path))) % 10**8}"
            module = sys.modules.get(mod_name)
            if module is None:
                loader_spec = importlib.util.spec_from_file_location(mod_name, path)
                module = importlib.util.module_from_spec(loader_spec)
                sys.modules[mod_name] = module
                loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(target)
    except RegistryError:
        raise
    except ImportError as exc:
        raise RegistryError(f"cannot import plug-in {spec!r}: {exc}") from exc
    try:
        return getattr(module, attr)
    except AttributeError:
        raise RegistryError(f"plug-in {spec!r}: module {target!r} has no attribute {attr!r}") from None


def _anchored(spec: str, folder: Path) -> str:
    """A ``file.py:attr`` spec with a relative path, made absolute against ``folder``."""
    target, sep, attr = spec.rpartition(":")
    if sep and target.endswith(".py") and not Path(target).is_absolute():
        return f"{(folder / target).resolve()}:{attr}"
    return spec


def _plugin_aliases(kind: str) -> dict[str, str]:
    aliases: dict[str, str] = {}
    for path in plugins_files():
        if not path.is_file():
            continue
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise RegistryError(f"plug-ins file {path} is not valid YAML: {exc}") from exc
        if not isinstance(data, dict) or not isinstance(data.get(kind, {}), dict):
            raise RegistryError(f"plug-ins file {path}: expected a mapping kind -> {{name: spec}}, field {kind!r}")
        aliases.update({str(k): _anchored(str(v), path.resolve().parent) for k, v in (data.get(kind) or {}).items()})
    return aliases


class Registry(Generic[T]):
    """Name -> entry table for one plug-in kind.

    Args:
        kind: plural noun, the section of the plug-ins file ("policies", "benchmarks").
        singular: the noun used in messages ("policy").
        builtin_modules: modules imported on the first lookup; they register the built-in entries.
    """

    def __init__(self, kind: str, singular: str, builtin_modules: Iterable[str] = ()):
        self.kind = kind
        self.singular = singular
        self._entries: dict[str, T] = {}
        self._builtin_modules = tuple(builtin_modules)
        self._loaded = False

    def _load_builtins(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for module in self._builtin_modules:
            importlib.import_module(module)

    def register(self, name: str | None = None) -> Callable[[T], T]:
        """Decorator registering a class or function under ``name`` (default: its ``name`` attribute or __name__)."""

        def decorator(obj: T) -> T:
            self.add(name or getattr(obj, "name", None) or obj.__name__, obj)  # type: ignore[union-attr]
            return obj

        return decorator

    def add(self, name: str, obj: T) -> None:
        if name in self._entries and self._entries[name] is not obj:
            raise RegistryError(f"{self.kind}: {name!r} is already registered (by {self._entries[name]!r})")
        self._entries[name] = obj

    def registered(self) -> dict[str, T]:
        """The entries registered in code (built-ins and anything imported so far), without plug-in aliases."""
        self._load_builtins()
        return dict(self._entries)

    def names(self) -> list[str]:
        self._load_builtins()
        return sorted(set(self._entries) | set(_plugin_aliases(self.kind)))

    def __contains__(self, name: str) -> bool:
        self._load_builtins()
        return name in self._entries or name in _plugin_aliases(self.kind)

    def get(self, name: str) -> T:
        """Resolve a name: registered entry, plug-ins-file alias, or import spec."""
        self._load_builtins()
        if name in self._entries:
            return self._entries[name]
        aliases = _plugin_aliases(self.kind)
        if name in aliases:
            obj = import_spec(aliases[name])
            self._entries.setdefault(name, obj)
            return obj
        if ":" in name or name.endswith(".py") or ("." in name and not name.startswith(".")):
            return import_spec(name)
        raise RegistryError(f"unknown {self.singular} {name!r}; known: {', '.join(self.names()) or '(none)'}")


BENCHMARKS: Registry[Any] = Registry("benchmarks", "benchmark", ["asscg.benchmarks"])
ADAPTERS: Registry[Any] = Registry("adapters", "adapter", ["asscg.benchmarks"])
POLICIES: Registry[Any] = Registry("policies", "policy", ["asscg.core.policies"])
