"""Step: local features of images → features.h5 (hloc layout, see :mod:`nocvl.features.base`)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..executors import Executor
from ..features.base import LocalFeatureExtractor
from ..images import chunks, iter_images
from ..io.h5 import KEYPOINTS
from ..workspace import Workspace
from .base import StepResult, fill_h5, not_stored
from .components import Component, LocalMatching, batch_size_of

IMAGES_PER_SHARD = 16


@dataclass
class ExtractTask:
    """Decode and describe a shard of images; returns ``[(name, h5 arrays), …]``."""

    extractor: Component
    image_root: Path
    batch_size: int = 1

    def setup(self) -> LocalFeatureExtractor:
        return self.extractor.build()

    def run(self, extractor: LocalFeatureExtractor, names: list[str]) -> list[tuple[str, dict[str, Any]]]:
        results = []
        for batch in chunks(
            iter_images(self.image_root, names, grayscale=extractor.grayscale), self.batch_size
        ):
            features = extractor.extract([image for _, image in batch])
            results += [(name, item.to_h5()) for (name, _), item in zip(batch, features)]
        return results


def extract_features(
    extractor: LocalFeatureExtractor | Component,
    image_root: Path,
    names: Iterable[str],
    output: Path,
    executor: Executor | None = None,
    batch_size: int = 1,
) -> StepResult:
    """Add to ``output`` the features of every image in ``names`` not yet in it."""
    unique, pending = not_stored(list(names))
    task = ExtractTask(Component.of("features", extractor), Path(image_root), batch_size)
    return fill_h5(
        output, KEYPOINTS, unique, pending, task, IMAGES_PER_SHARD, executor, "local features", "img"
    )


def local_features(
    names: Iterable[str],
    image_root: Path,
    local: LocalMatching,
    workspace: Workspace,
    executor: Executor | None = None,
) -> StepResult:
    """Step: the run's local features of ``names`` → the workspace's features file of its extractor."""
    extractor = local.features
    output = local.features_file(workspace)
    return extract_features(extractor, image_root, names, output, executor, batch_size_of(extractor.instance))
