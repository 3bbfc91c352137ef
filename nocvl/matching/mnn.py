"""Mutual nearest neighbours with Lowe's ratio test, on unit-norm descriptors.

A pair costs one (N0, D) × (D, N1) float32 product and a few reductions of the
similarity (docs/performance.md measures each). Stacking several pairs into one product
was measured no faster, so pairs are matched one product each.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cache
from numbers import Real
from typing import Any

import numpy as np
from threadpoolctl import ThreadpoolController

from ..errors import ConfigError
from ..features.base import LocalFeatures
from ..options import from_options


@dataclass(frozen=True)
class MutualNNConfig:
    ratio: float | None = 0.9  # Lowe's ratio on distances; None disables it
    max_distance: float | None = None  # on L2 distance between unit descriptors

    def __post_init__(self) -> None:
        # Unit descriptors are at most 2 apart; a ratio above 1 would keep every mutual match.
        for option, value, upper in (("ratio", self.ratio, 1.0), ("max_distance", self.max_distance, 2.0)):
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, Real) or not 0 < value <= upper
            ):
                example = 0.9 if option == "ratio" else 0.7
                raise ConfigError(
                    f"mnn: {option} must be a number in (0, {upper:g}] or null (off), not "
                    f"{value!r}; pass e.g. --matcher-opt {option}={example}"
                )


@cache
def numpy_blas() -> Any:
    """numpy's BLAS, to be limited around the products: found once per process."""
    return ThreadpoolController().select(user_api="blas")


def mutual_nn_match(
    desc0: np.ndarray, desc1: np.ndarray, ratio: float | None, max_distance: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """desc0 (N0, D), desc1 (N1, D) float32 unit rows → matches0 (N0,) int32 with -1 where
    unmatched, and scores0 (N0,) float32, the similarity of each match (0 where unmatched).

    Row i matches column j when j is the row's best and i the column's best (the first
    row reaching the column's maximum, argmax's tie rule). In numpy: its BLAS product and
    reductions along contiguous rows were faster than torch's here (docs/performance.md) and
    leave torch unimported by a SIFT run. The product runs on one BLAS thread:
    OpenBLAS rounds it differently on one and on two threads, and a pair must give the same
    bits in every process of every executor."""
    n0 = len(desc0)
    if n0 == 0 or len(desc1) == 0:
        return np.full(n0, -1, np.int32), np.zeros(n0, np.float32)
    with numpy_blas().limit(limits=1):
        similarity = desc0 @ desc1.T  # (N0, N1)
    rows = np.arange(n0)
    nn01 = similarity.argmax(axis=1)
    best = similarity[rows, nn01]
    column_best = similarity.max(axis=0)  # a reduction down the rows: no transposed copy
    keep = best == column_best[nn01]
    tied = np.flatnonzero((similarity == column_best).sum(axis=0) > 1)
    if len(tied):  # rare: the column's best is reached by several rows; the first one wins
        claimed = np.flatnonzero(keep & np.isin(nn01, tied))
        first = [np.flatnonzero(similarity[:, nn01[i]] == best[i])[0] for i in claimed]
        keep[claimed] = claimed == np.asarray(first, dtype=np.int64)
    distance = np.sqrt(np.maximum(2 - 2 * best, 0))
    if ratio is not None and similarity.shape[1] > 1:
        similarity[rows, nn01] = -np.inf  # the product is ours: the row's second best in place
        second = np.sqrt(np.maximum(2 - 2 * similarity.max(axis=1), 0))
        keep &= distance <= ratio * second
    if max_distance is not None:
        keep &= distance <= max_distance
    return np.where(keep, nn01, -1).astype(np.int32), np.where(keep, best, 0).astype(np.float32)


class MutualNNMatcher:
    def __init__(self, **options: Any):
        self.config = from_options(MutualNNConfig, options, "--matcher-opt of mnn")

    def identity(self) -> dict[str, Any]:
        return {"name": "mnn", **asdict(self.config)}

    def check_features(self, features_identity: dict[str, Any]) -> None:
        """Any descriptor works: mutual NN needs no training."""

    def match(self, pairs: list[tuple[LocalFeatures, LocalFeatures]]) -> list[tuple[np.ndarray, np.ndarray]]:
        return [
            mutual_nn_match(f0.descriptors, f1.descriptors, self.config.ratio, self.config.max_distance)
            for f0, f1 in pairs
        ]
