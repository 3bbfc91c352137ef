"""What every dataset adapter produces: images, queries with cameras, a reference model.

A :class:`Dataset` is plain data. Adapters (one module each) know a benchmark's folder
layout and build it; the pipeline only ever sees this type.
"""

from __future__ import annotations

import posixpath
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Protocol

from ..io.text import CameraSpec, Pose


@dataclass(frozen=True)
class Query:
    """A query image, its camera, and what is known of when and where it was taken."""

    name: str  # relative to Dataset.image_root, e.g. "query/night/nexus5x/IMG_1.jpg"
    camera: CameraSpec
    condition: str = "unknown"  # "day", "night", a RobotCar condition, or "unknown"
    capture_time: str | None = None  # ISO 8601 in UTC, when known
    latitude: float | None = None
    longitude: float | None = None


def basename(name: str) -> str:
    return posixpath.basename(name)


@dataclass(frozen=True)
class Dataset:
    name: str
    image_root: Path
    database: tuple[str, ...]  # image names relative to image_root
    queries: tuple[Query, ...]
    reference_model: Path  # a COLMAP model folder (text or binary) holding the database
    ground_truth: Mapping[str, Pose] | None = None  # query name → world→camera pose
    submission_name: Callable[[str], str] = basename  # query name → results-file name
    retrieval_group: Callable[[str], str] | None = None  # restrict retrieval to one group
    metadata: Mapping[str, object] = field(default_factory=dict)

    @property
    def conditions(self) -> list[str]:
        return sorted({query.condition for query in self.queries})

    def query(self, name: str) -> Query:
        for query in self.queries:
            if query.name == name:
                return query
        raise KeyError(name)


class DatasetSpec(Protocol):
    """A registry entry: knows where a dataset lives and how to load it."""

    name: str
    description: str
    url: str  # where to get it

    def missing_files(self, data_root: Path) -> list[Path]:
        """The files that must exist before ``load`` can work; empty when present."""

    def load(self, data_root: Path, **options: object) -> Dataset: ...
