"""Step: match image pairs → matches.h5 (hloc layout, see :mod:`nocvl.matching.base`)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..executors import Executor
from ..images import chunks
from ..io.h5 import MATCHES, open_for_reading, pair_key
from ..matching.base import (
    FeatureCache,
    Matcher,
    stored_pair_keys,
    to_original_indices,
    unique_pairs,
)
from ..workspace import Workspace
from .base import StepResult, fill_h5
from .components import Component, LocalMatching

PAIRS_PER_SHARD = 64
PAIRS_PER_CALL = 16  # pairs handed to the matcher at once


@dataclass
class MatcherState:
    matcher: Matcher
    features: h5py.File
    cache: FeatureCache
    subsets: dict[str, np.ndarray]


@dataclass
class MatchTask:
    """Match a shard of pairs; returns ``[(pair key, h5 arrays), …]``.

    ``subsets``: image name → the only keypoints of that image the matcher sees
    (localization-aware matching: the database keypoints that carry a 3-D point, see
    :func:`~nocvl.matching.base.keypoints_with_3d`); the matches written still index every
    keypoint."""

    matcher: Component
    features: Path
    subsets: Mapping[str, np.ndarray] = field(default_factory=dict)

    def setup(self) -> MatcherState:
        handle = open_for_reading(self.features, "local features")
        return MatcherState(
            self.matcher.build(), handle, FeatureCache(handle, subsets=self.subsets), dict(self.subsets)
        )

    def run(self, state: MatcherState, pairs: list[tuple[str, str]]) -> list[tuple[str, dict[str, Any]]]:
        results = []
        for batch in chunks(pairs, PAIRS_PER_CALL):
            matched = state.matcher.match([(state.cache[a], state.cache[b]) for a, b in batch])
            for (a, b), (matches0, scores0) in zip(batch, matched):
                if a in state.subsets or b in state.subsets:
                    count0 = int(state.features[a]["keypoints"].shape[0])
                    matches0, scores0 = to_original_indices(
                        matches0, scores0, count0, state.subsets.get(a), state.subsets.get(b)
                    )
                results.append(
                    (
                        pair_key(a, b),
                        {
                            "matches0": matches0.astype(np.int32),
                            "matching_scores0": scores0.astype(np.float32),
                        },
                    )
                )
        return results


def match_pairs(
    matcher: Matcher | Component,
    features: Path,
    pairs: Iterable[tuple[str, str]],
    output: Path,
    executor: Executor | None = None,
    subsets: Mapping[str, np.ndarray] | None = None,
    description: str = "matching",
) -> StepResult:
    """Match every pair not yet in ``output`` (either direction counts as the same pair)."""
    unique = unique_pairs(pairs)

    def pending(done: set[str]) -> list[tuple[str, str]]:
        stored = stored_pair_keys(done)
        todo = [
            (a, b) for a, b in unique if frozenset((a.replace("/", "-"), b.replace("/", "-"))) not in stored
        ]
        return sorted(todo)  # pairs sharing their first image meet in one shard: the cache hits

    task = MatchTask(Component.of("matcher", matcher), Path(features), subsets or {})
    return fill_h5(output, MATCHES, unique, pending, task, PAIRS_PER_SHARD, executor, description, "pair")


def local_matches(
    pairs: Iterable[tuple[str, str]],
    features: StepResult,
    local: LocalMatching,
    workspace: Workspace,
    executor: Executor | None,
    description: str,
    subsets: Mapping[str, np.ndarray] | None = None,
) -> StepResult:
    """Step: the run's matches of ``pairs`` → the workspace's matches file of its features and
    matcher (one file for the database, re-ranking and query pairs: nothing is matched twice)."""
    output = local.matches_file(workspace)
    return match_pairs(local.matcher, features.path, pairs, output, executor, subsets, description)
