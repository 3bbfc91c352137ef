"""Building registered components from their configuration, in the driver or in a worker."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..config import ComponentConfig
from ..errors import ConfigError
from ..options import from_options
from ..registry import Registry


def registry(kind: str) -> Registry[Callable[..., Any]]:
    """The registry of ``kind`` ("features", "matcher", "retrieval"), imported lazily."""
    if kind == "features":
        from ..features import EXTRACTORS

        return EXTRACTORS
    if kind == "matcher":
        from ..matching import MATCHERS

        return MATCHERS
    if kind == "retrieval":
        from ..retrieval import RETRIEVERS

        return RETRIEVERS
    raise ValueError(f"no registry of kind {kind!r}")


def create(kind: str, component: ComponentConfig) -> Any:
    """The component a user named (a registered name, an entry point, or — typed on the
    command line or in code — ``package.module:factory``), built with its options, checked
    first against the factory's signature (:func:`~nocvl.options.check_options`; a factory
    that takes ``**options`` checks those against the config it hands them to). Names read
    from data files are checked against the registered ones where they are read."""
    factory = registry(kind).load(component.name, user_supplied=True)
    flag = "--feature-opt" if kind == "features" else f"--{kind}-opt"  # retrieval: also --db-retrieval-opt
    return from_options(factory, component.options, f"{flag} of {component.name}")


@dataclass
class Component:
    """A component to use in a shard task: built once per worker from its configuration.

    In-process the driver's own instance is used (no second build); it never travels to
    a worker process, which builds its own from ``config``."""

    kind: str
    config: ComponentConfig | None
    instance: Any = field(default=None, compare=False, repr=False)

    def build(self) -> Any:
        if self.instance is not None:
            return self.instance
        assert self.config is not None
        return create(self.kind, self.config)

    def __getstate__(self) -> dict[str, Any]:
        if self.config is None:
            raise ConfigError(
                f"a {self.kind} given as a Python object cannot be sent to worker processes; "
                "register it (an entry point) and pass its name, or use --executor local"
            )
        return {"kind": self.kind, "config": self.config, "instance": None}


def batch_size_of(component: Any) -> int:
    """Images or pairs a component takes per call: its ``batch_size`` option (the learned
    extractors and LightGlue have one, bounded on a GPU), else 1."""
    return int(getattr(component, "batch_size", 1) or 1)
