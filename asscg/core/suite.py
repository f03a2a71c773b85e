"""Suite factories: what the ``BENCHMARKS`` registry holds, and how a run builds its suite and adapter.

A :class:`SuiteFactory` names a benchmark's typed options (a dataclass loaded strictly from
``benchmark.options``: an unknown key fails naming it) and builds a :class:`~asscg.core.protocols.Suite` from
them. It may also contribute command-line sub-commands (``commands``), so suite-specific tools reach the CLI
without the CLI knowing any benchmark by name.

Adapters travel separately from the options: ``benchmark.adapter`` names a registered adapter (``ADAPTERS``), an
import path or a file path, called as ``factory(benchmark, **benchmark.adapter_options)``; without it the suite's
own adapter is built with the same options. ``"planner:NAME"`` runs one of the suite's reference planners alone.

Suites and adapters are rebuilt inside worker processes from plain data (name, options, adapter spec), and
built once per process.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Mapping

from .config import from_dict, to_dict
from .protocols import Capability, ContractError, Suite
from .registry import ADAPTERS, BENCHMARKS


@dataclass(frozen=True)
class SuiteFactory:
    """A registered benchmark suite.

    Attributes:
        name: registry name.
        options: the dataclass of the suite's options (``benchmark.options``); its ``__post_init__`` validates.
        build: ``options -> Suite``.
        commands: optional ``() -> typer.Typer`` with the suite's own CLI tools (imported only when used).
        summary: one line for ``asscg list``.
        test_options: options of a tiny instance the contract tests run end to end (None: the defaults).
        slow_model: optional checkpoint directory of the suite's built-in language-model slow planner, which
            ``asscg serve-slow`` serves when no ``--model`` is given.
        slow_model_name: the id it is served under (default: the directory's name).
    """

    name: str
    options: type
    build: Callable[[Any], Suite]
    commands: Callable[[], Any] | None = None
    summary: str = ""
    test_options: Mapping[str, Any] | None = None
    slow_model: Path | None = None
    slow_model_name: str | None = None

    def __post_init__(self):
        if not dataclasses.is_dataclass(self.options):
            raise TypeError(f"suite {self.name!r}: options must be a dataclass type, got {self.options!r}")

    def load_options(self, options: Mapping[str, Any] | None) -> Any:
        """The typed options from a plain mapping, strictly (errors name ``benchmark.options.<key>``)."""
        return from_dict(self.options, options or {}, source=f"benchmark {self.name!r}", prefix="benchmark.options")


@dataclass(frozen=True)
class AdapterEntry:
    """A registered adapter (``ADAPTERS``): the suite it plans for and its factory
    ``build(benchmark, **adapter_options) -> adapter``. A plain callable found by import path works too."""

    suite: str
    build: Callable[..., Any]
    summary: str = ""


def suite_factory(name: str) -> SuiteFactory:
    """The registered factory of ``name`` (a registry name, alias, ``module:attr`` or ``file.py:attr``)."""
    entry = BENCHMARKS.get(name)
    if not isinstance(entry, SuiteFactory):
        raise ContractError(f"benchmark {name!r} resolves to {entry!r}, which is not a SuiteFactory "
                            "(see asscg.core.suite and docs/adapters.md)")
    return entry


def builtin_slow_model(name: str | None = None) -> tuple[Path, str | None]:
    """(checkpoint directory, served id or None) of the built-in slow model of suite ``name``; with ``name`` None,
    of the one registered suite that declares one. A ``ContractError`` says which suites have one."""
    have = {n: e for n, e in BENCHMARKS.registered().items() if isinstance(e, SuiteFactory) and e.slow_model}
    if name is not None:
        factory = suite_factory(name)
        if factory.slow_model is None:
            raise ContractError(f"benchmark {name!r} declares no built-in slow model (suites that do: "
                                f"{sorted(have) or 'none'}); pass --model DIR")
    elif len(have) == 1:
        (factory,) = have.values()
    else:
        raise ContractError(f"no --model given and {len(have)} registered suites declare a built-in slow model "
                            f"({sorted(have) or 'none'}); pass --model DIR or --benchmark NAME")
    return Path(factory.slow_model), factory.slow_model_name


def resolved_options(name: str, options: Mapping[str, Any] | None) -> dict[str, Any]:
    """The full options of a suite (defaults filled in), as plain data: what a run's config.yaml records."""
    return to_dict(suite_factory(name).load_options(options))


@lru_cache(maxsize=8)
def _cached_suite(name: str, options_json: str) -> Suite:
    factory = suite_factory(name)
    suite = factory.build(factory.load_options(json.loads(options_json)))
    if not isinstance(suite, Suite):
        raise ContractError(f"benchmark {name!r}: its factory returned {type(suite).__name__}, expected a Suite")
    return suite


def make_suite(name: str, options: Mapping[str, Any] | None = None) -> Suite:
    """Build (once per process) the suite registered as ``name`` with ``options``."""
    return _cached_suite(name, json.dumps(dict(options or {}), sort_keys=True))


@lru_cache(maxsize=16)
def _cached_adapter(name: str, options_json: str, spec: str | None, adapter_json: str) -> tuple[Any, bool]:
    suite = _cached_suite(name, options_json)
    adapter_options = json.loads(adapter_json)
    if spec and spec.startswith("planner:"):
        planner = spec.split(":", 1)[1]
        if planner not in suite.planners:
            raise KeyError(f"benchmark {name!r} has no reference planner {planner!r}; it has: "
                           f"{', '.join(sorted(suite.planners)) or 'none'}")
        return suite.planners[planner]()
    if spec:
        entry = ADAPTERS.get(spec)
        if isinstance(entry, AdapterEntry):
            if entry.suite != suite.name:
                raise ContractError(f"adapter {spec!r} plans for suite {entry.suite!r}, not {suite.name!r}")
            return entry.build(suite.benchmark, **adapter_options), False
        return entry(suite.benchmark, **adapter_options), False
    return suite.make_adapter(**adapter_options), False


def make_adapter(name: str, options: Mapping[str, Any] | None = None, spec: str | None = None,
                 adapter_options: Mapping[str, Any] | None = None) -> tuple[Any, bool]:
    """(adapter, privileged) for a suite: ``spec`` None = the suite's own adapter; a registered adapter name or
    import path; or ``"planner:NAME"`` (a reference planner, privileged when it reads the world's state)."""
    return _cached_adapter(name, json.dumps(dict(options or {}), sort_keys=True), spec,
                           json.dumps(dict(adapter_options or {}), sort_keys=True))


def check_capabilities(suite: Suite, adapter: Any | None = None) -> None:
    """A suite's declared capabilities are real: the benchmark (and adapter) have the methods they promise."""
    from .protocols import EpisodeExporter, Forkable, PrivilegedWorld

    needs = {Capability.PRIVILEGED_STATE: [(suite.benchmark, PrivilegedWorld)],
             Capability.SAVE_EPISODE: [(suite.benchmark, EpisodeExporter)],
             Capability.FORK: [(suite.benchmark, Forkable)] + ([(adapter, Forkable)] if adapter is not None else [])}
    for cap in suite.capabilities:
        for obj, proto in needs[cap]:
            if not isinstance(obj, proto):
                raise ContractError(f"suite {suite.name!r} declares {cap.value!r} but {type(obj).__name__} is not "
                                    f"a {proto.__name__}")
