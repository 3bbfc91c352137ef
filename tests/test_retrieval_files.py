"""``pairs-file`` and ``descriptors`` retrievers, and the chunked / approximate search."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from nocvl.errors import ConfigError, InputFileError, MissingFileError
from nocvl.io.h5 import GLOBAL_DESCRIPTOR, ResumableH5Writer
from nocvl.io.text import read_pairs
from nocvl.retrieval import RETRIEVERS
from nocvl.retrieval.files import DescriptorsRetriever, PairsFileRetriever
from nocvl.retrieval.index import IndexConfig, exact_search_chunked, merge_top_n, search_h5
from nocvl.retrieval.search import top_n

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
HLOC_PAIRS = SHARED / "hloc_pairs" / "aachen_v1.1" / "pairs-query-netvlad50.txt"


@pytest.mark.skipif(not HLOC_PAIRS.exists(), reason="shared reference data absent")
def test_hloc_aachen_netvlad_pairs_are_accepted_and_capped_in_file_order() -> None:
    lines = read_pairs(HLOC_PAIRS)
    per_query: dict[str, list[str]] = defaultdict(list)
    for query, db in lines:
        per_query[query].append(db)
    queries, database = list(per_query), sorted({db for _, db in lines})
    assert any(q.startswith("query/night/nexus5x/") for q in queries) and database[0].startswith("db/")
    retriever = RETRIEVERS.load("pairs-file")(path=str(HLOC_PAIRS))
    assert retriever.pairs(queries, database, 50) == lines
    capped = retriever.pairs(queries, database, 5)
    assert capped == [(q, db) for q in queries for db in per_query[q][:5]]


def write_pairs_file(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_unknown_names_fail_with_file_line_and_fix(tmp_path: Path) -> None:
    pairs = write_pairs_file(tmp_path / "pairs.txt", "# comment\nq/1.jpg db/1.jpg\n\nq/1.jpg db/9.jpg\n")
    retriever = PairsFileRetriever(path=str(pairs))
    with pytest.raises(InputFileError) as error:
        retriever.pairs(["q/1.jpg"], ["db/1.jpg", "db/2.jpg"], 10)
    message = str(error.value)
    assert message.startswith(f"{pairs}:4: 'db/9.jpg' is not a database image") and "Fix:" in message
    with pytest.raises(InputFileError, match=r"pairs.txt:2: 'q/1.jpg' is not a query"):
        retriever.pairs(["q/2.jpg"], ["db/1.jpg", "db/9.jpg"], 10)


def test_malformed_line_and_missing_file(tmp_path: Path) -> None:
    pairs = write_pairs_file(tmp_path / "pairs.txt", "q/1.jpg db/1.jpg\nq/1.jpg db/2.jpg 0.9\n")
    with pytest.raises(InputFileError, match=r"pairs.txt:2: expected 2 image names, found 3"):
        PairsFileRetriever(path=str(pairs)).pairs(["q/1.jpg"], ["db/1.jpg", "db/2.jpg"], 5)
    with pytest.raises(ConfigError, match="path=FILE"):
        PairsFileRetriever()
    with pytest.raises(MissingFileError):
        PairsFileRetriever(path=str(tmp_path / "absent.txt"))


def test_repeated_lines_count_once_and_queries_keep_dataset_order(tmp_path: Path) -> None:
    pairs = write_pairs_file(tmp_path / "p.txt", "b a1\na a1\nb a1\nb a2\nb a3\n")
    got = PairsFileRetriever(path=str(pairs)).pairs(["a", "b"], ["a1", "a2", "a3"], 2)
    assert got == [("a", "a1"), ("b", "a1"), ("b", "a2")]


def test_pairs_file_identity_follows_content(tmp_path: Path) -> None:
    one = write_pairs_file(tmp_path / "one.txt", "q d1\n")
    two = write_pairs_file(tmp_path / "two.txt", "q d2\n")
    same = write_pairs_file(tmp_path / "same.txt", "q d1\n")
    ids = [PairsFileRetriever(path=str(p)).identity() for p in (one, two, same)]
    assert ids[0] != ids[1] and ids[0] == ids[2]


def clustered(rng: np.random.Generator, count: int, dim: int, centres: np.ndarray) -> np.ndarray:
    """Unit vectors near random centres: structured like real place descriptors."""
    data = centres[rng.integers(0, len(centres), count)] + 0.3 * rng.standard_normal((count, dim))
    return (data / np.linalg.norm(data, axis=1, keepdims=True)).astype(np.float32)


@pytest.fixture(scope="module")
def descriptor_file(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, list[str], list[str], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    dim = 32
    centres = rng.standard_normal((30, dim))
    db, queries = clustered(rng, 1500, dim, centres), clustered(rng, 25, dim, centres)
    db_names = [f"db/{i:05d}.jpg" for i in range(len(db))]
    query_names = [f"query/night/{i}.jpg" for i in range(len(queries))]
    path = tmp_path_factory.mktemp("descriptors") / "global-feats.h5"
    with ResumableH5Writer(path, GLOBAL_DESCRIPTOR, shard_size=2000) as writer:
        for name, vector in [*zip(db_names, db), *zip(query_names, queries)]:
            writer.add(name, {GLOBAL_DESCRIPTOR: vector})
    return path, query_names, db_names, queries, db


def test_descriptors_retriever_returns_exact_top_n(descriptor_file) -> None:
    path, query_names, db_names, queries, db = descriptor_file
    retriever = RETRIEVERS.load("descriptors")(path=str(path), chunk_size=400)
    assert retriever.dim == 32
    got = retriever.pairs(query_names, db_names, 7)
    order = np.argsort(-(queries @ db.T), axis=1, kind="stable")[:, :7]
    assert got == [(q, db_names[i]) for q, row in zip(query_names, order) for i in row]


@pytest.mark.parametrize("kind", ["ivf", "hnsw"])
def test_approximate_indexes_find_the_exact_neighbours_on_structured_data(descriptor_file, kind: str) -> None:
    path, query_names, db_names, queries, db = descriptor_file
    exact = set(DescriptorsRetriever(path=str(path)).pairs(query_names, db_names, 10))
    approximate = DescriptorsRetriever(path=str(path), kind=kind, chunk_size=500, nprobe=4)
    found = approximate.pairs(query_names, db_names, 10)
    assert len(found) == len(exact)
    assert len(exact & set(found)) / len(exact) > 0.9  # recall@10 against exact search
    assert approximate.identity()["index"]["kind"] == kind
    if kind == "ivf":  # seeded training: the same pairs every run
        assert found == DescriptorsRetriever(path=str(path), kind=kind, chunk_size=500, nprobe=4).pairs(
            query_names, db_names, 10
        )


def test_chunked_exact_search_equals_one_shot_search() -> None:
    rng = np.random.default_rng(1)
    queries, db = (
        rng.standard_normal((9, 16)).astype(np.float32),
        rng.standard_normal((1000, 16)).astype(np.float32),
    )
    chunks = [db[i : i + 128] for i in range(0, len(db), 128)]
    scores, indices = exact_search_chunked(queries, chunks, 12)
    want_scores, want_indices = top_n(queries, db, 12)
    np.testing.assert_array_equal(indices, want_indices)
    np.testing.assert_allclose(scores, want_scores, rtol=1e-5)
    assert exact_search_chunked(queries, chunks[:1], 500)[1].shape == (9, 128)  # n above the database size


def test_merge_breaks_ties_by_lower_index() -> None:
    scores = np.array([[0.5, 0.9, 0.5, 0.1]], np.float32)
    indices = np.array([[7, 3, 2, 0]])
    merged_scores, merged_indices = merge_top_n(scores, indices, 3)
    assert merged_indices.tolist() == [[3, 2, 7]] and merged_scores.tolist()[0][0] == pytest.approx(0.9)


def test_descriptor_errors_are_clear(descriptor_file) -> None:
    path, query_names, db_names, *_ = descriptor_file
    retriever = DescriptorsRetriever(path=str(path))
    with pytest.raises(InputFileError, match=r"global-feats.h5: no global descriptor for 'db/absent.jpg'"):
        retriever.pairs(query_names, [*db_names, "db/absent.jpg"], 5)
    with pytest.raises(ConfigError, match="unknown index kind 'lsh'; valid kinds: flat, ivf, hnsw"):
        DescriptorsRetriever(path=str(path), kind="lsh")
    with pytest.raises(
        ConfigError, match=r"--retrieval-opt of descriptors: unknown option\(s\) probes; valid: kind "
    ):
        DescriptorsRetriever(path=str(path), probes=3)
    scores, indices = search_h5(np.zeros((1, 32), np.float32), path, db_names[:3], 10, IndexConfig())
    assert indices.shape == (1, 3)
