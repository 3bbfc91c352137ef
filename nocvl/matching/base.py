"""Matching: the matcher protocol and the step that writes matches.h5.

matches.h5 follows hloc: per pair a group ``pair_key(name0, name1)`` with ``matches0``
(N0,) int32, the index into name1's keypoints or -1, and ``matching_scores0`` (N0,).
A pair and its reverse are the same work: the step keeps one direction, and readers
swap on the fly (:func:`nocvl.io.h5.read_matches`).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any, Iterable, Protocol

import h5py
import numpy as np
from tqdm import tqdm

from ..features.base import LocalFeatures, read_features
from ..io.h5 import MATCHES, ResumableH5Writer, open_for_reading, pair_key


class Matcher(Protocol):
    def identity(self) -> dict[str, Any]:
        """Everything the output depends on (name, weights, options): the cache key."""

    def check_features(self, features_identity: dict[str, Any]) -> None:
        """Raise ConfigError when the matcher cannot match these features."""

    def match(
        self, pairs: list[tuple[LocalFeatures, LocalFeatures]]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """(matches0 int32 (N0,), scores0 float32 (N0,)) for each pair of a batch."""


def unique_pairs(pairs: Iterable[tuple[str, str]]) -> list[tuple[str, str]]:
    """Drop self-pairs and repeats, counting (a, b) and (b, a) as one."""
    seen: set[frozenset[str]] = set()
    kept = []
    for a, b in pairs:
        key = frozenset((a, b))
        if a != b and key not in seen:
            seen.add(key)
            kept.append((a, b))
    return kept


def stored_pair_keys(done: set[str]) -> set[frozenset[str]]:
    return {frozenset(key.split("/")) for key in done}


class FeatureCache:
    """The most recently used features, since one image appears in many pairs."""

    def __init__(self, handle: h5py.File, capacity: int = 256):
        self.handle = handle
        self.capacity = capacity
        self._items: OrderedDict[str, LocalFeatures] = OrderedDict()

    def __getitem__(self, name: str) -> LocalFeatures:
        if name in self._items:
            self._items.move_to_end(name)
        else:
            self._items[name] = read_features(self.handle, name)
            if len(self._items) > self.capacity:
                self._items.popitem(last=False)
        return self._items[name]


def match_pairs(
    matcher: Matcher,
    features: Path,
    pairs: Iterable[tuple[str, str]],
    output: Path,
    batch_size: int = 16,
) -> int:
    """Match every pair not yet in ``output`` (either direction); returns the count."""
    with ResumableH5Writer(output, MATCHES) as writer:
        done = stored_pair_keys(writer.done())
        todo = [
            (a, b) for a, b in unique_pairs(pairs)
            if frozenset((a.replace("/", "-"), b.replace("/", "-"))) not in done
        ]
        if not todo:
            return 0
        # Group pairs by their first image so the cache hits and batches share features.
        todo.sort()
        with open_for_reading(features, "local features") as handle:
            cache = FeatureCache(handle)
            progress = tqdm(total=len(todo), desc="matching", unit="pair", leave=False)
            for start in range(0, len(todo), batch_size):
                batch = todo[start : start + batch_size]
                results = matcher.match([(cache[a], cache[b]) for a, b in batch])
                for (a, b), (matches0, scores0) in zip(batch, results):
                    writer.add(
                        pair_key(a, b),
                        {"matches0": matches0.astype(np.int32),
                         "matching_scores0": scores0.astype(np.float32)},
                    )
                progress.update(len(batch))
            progress.close()
    return len(todo)
