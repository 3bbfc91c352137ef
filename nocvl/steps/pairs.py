"""Step: retrieval pairs — the top-N database images per query → pairs-query-*.txt (hloc)."""

from __future__ import annotations

from dataclasses import dataclass

from ..datasets.base import Dataset
from ..retrieval.base import CustomRanking, PairsProvider
from ..retrieval.search import read_descriptors, retrieval_pairs
from .descriptors import Descriptors, Retrieval, names_by_file


@dataclass(frozen=True)
class RankedPairs:
    pairs: list[tuple[str, str]]  # (query, database image), rank order within a query

    def ranked(self) -> dict[str, list[str]]:
        """Query → retrieved database images, best first."""
        ranked: dict[str, list[str]] = {}
        for query, db in self.pairs:
            ranked.setdefault(query, []).append(db)
        return ranked


def rank_database(
    dataset: Dataset, descriptors: Descriptors | None, retrieval: Retrieval, num_pairs: int
) -> RankedPairs:
    """Step: the ``num_pairs`` best database images per query, queries in the dataset's order:
    from the descriptors (by inner product, or by the retriever's own :class:`CustomRanking`),
    or straight from a :class:`PairsProvider`. In memory: the pairs file is written once the
    order is final (after re-ranking)."""
    provider, search = retrieval.model, retrieval.search
    queries = [q.name for q in dataset.queries]
    database = list(dataset.database)
    if descriptors is None:
        assert isinstance(provider, PairsProvider)
        return RankedPairs(provider.pairs(queries, database, num_pairs))
    pairs: list[tuple[str, str]] = []
    for path, names in names_by_file(queries, descriptors.queries).items():
        if isinstance(provider, CustomRanking):
            rows = provider.rank(
                read_descriptors(path, names), read_descriptors(descriptors.database, database), num_pairs
            )
            pairs += [(query, database[i]) for query, row in zip(names, rows) for i in row if i >= 0]
        else:
            pairs += retrieval_pairs(
                names, database, path, descriptors.database, num_pairs, dataset.retrieval_group, search
            )
    order = {name: i for i, name in enumerate(queries)}
    pairs.sort(key=lambda pair: order[pair[0]])  # stable: rank order kept per query
    return RankedPairs(pairs)
