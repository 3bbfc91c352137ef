"""Building registered components from their configuration, in the driver or in a worker."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ComponentConfig
from ..errors import ConfigError
from ..matching.base import LocalizationAwareMatcher, keypoints_with_3d
from ..options import from_options
from ..registry import Registry
from ..workspace import Workspace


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

    @property
    def name(self) -> str:
        """The registered name it was built from (a Python object's type name otherwise)."""
        return self.config.name if self.config is not None else type(self.instance).__name__

    @classmethod
    def of(cls, kind: str, value: Any) -> Component:
        """``value`` itself when it is a Component, else an instance wrapped as one (in-process
        only): the file-level writers take either, the pipeline's steps pass Components."""
        return value if isinstance(value, Component) else cls(kind, None, value)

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


@dataclass(frozen=True)
class LocalMatching:
    """The run's local features and matcher, built and checked together (the matcher's weights
    must fit the features), with the identities that name their cache files."""

    features: Component
    matcher: Component
    identities: tuple[dict[str, Any], dict[str, Any]]  # (extractor's, matcher's)

    @classmethod
    def create(cls, features: ComponentConfig, matcher: ComponentConfig) -> LocalMatching:
        extractor, matching = create("features", features), create("matcher", matcher)
        matching.check_features(extractor.identity())
        return cls(
            Component("features", features, extractor),
            Component("matcher", matcher, matching),
            (extractor.identity(), matching.identity()),
        )

    def record(self) -> dict[str, Any]:
        """Their identities as metrics.json's ``components`` records them."""
        return {"features": self.identities[0], "matcher": self.identities[1]}

    def query_subsets(self, reference_model: Path) -> dict[str, np.ndarray] | None:
        """The only database keypoints query matching may use: those with a 3-D point in the
        reference model, for a matcher that asks (LightGlue's ``db_3d_only``); else None (all)."""
        matcher = self.matcher.instance
        if isinstance(matcher, LocalizationAwareMatcher) and matcher.db_3d_only:
            return keypoints_with_3d(reference_model)
        return None

    def features_file(self, workspace: Workspace) -> Path:
        return workspace.features(self.identities[0])

    def matches_file(self, workspace: Workspace) -> Path:
        """One file for every pair the run matches: database, re-ranking and query pairs."""
        return workspace.matches(*self.identities)


def batch_size_of(component: Any) -> int:
    """Images or pairs a component takes per call: its ``batch_size`` option (the learned
    extractors and LightGlue have one, bounded on a GPU), else 1."""
    return int(getattr(component, "batch_size", 1) or 1)
