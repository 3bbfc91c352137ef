"""Step: geometric re-ranking — each query's top-N re-ordered by the matches a fundamental
matrix verifies (:mod:`nocvl.retrieval.rerank`).

The shortlist is matched by the run's own matcher into the run's matches file, so the
pairs matched here are the very pairs localization reads afterwards: nothing is matched
twice.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..executors import Executor
from ..retrieval.rerank import rerank, shortlist_pairs, verified_inliers
from ..workspace import Workspace
from .base import StepResult
from .components import LocalMatching
from .matches import local_matches


@dataclass(frozen=True)
class Reranked(StepResult):
    """The matches of the shortlists (``path``) and the order they gave."""

    ranked: dict[str, list[str]]  # query → database images, best first


def geometric_rerank(
    ranked: Mapping[str, list[str]],
    features: StepResult,
    n: int,
    local: LocalMatching,
    workspace: Workspace,
    executor: Executor | None = None,
    subsets: Mapping[str, np.ndarray] | None = None,
) -> Reranked:
    """Step: each query's top-``n`` matched and re-ordered by its verified matches."""
    shortlist = shortlist_pairs(ranked, n)
    matched = local_matches(shortlist, features, local, workspace, executor, "re-ranking matches", subsets)
    counts = verified_inliers(features.path, matched.path, shortlist)
    reordered = rerank(ranked, n, lambda query, db: counts[query, db])
    return Reranked(matched.path, matched.computed, matched.total, ranked=reordered)
