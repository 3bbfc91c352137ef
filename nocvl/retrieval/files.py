"""Retrieval from ready files: a pairs list (``pairs-file``) or global descriptors
(``descriptors``, an hloc global-descriptors h5).

Neither sees images. Both give ``pairs(query_names, db_names, n)``, which the pipeline
calls instead of encoding images, and an ``identity`` holding the file's sha256, so a
changed file recomputes everything downstream.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import h5py

from ..config import file_sha256
from ..errors import ConfigError, InputFileError, MissingFileError
from ..io.h5 import GLOBAL_DESCRIPTOR, open_for_reading
from ..io.text import content_lines, read_pairs
from ..options import from_options
from .index import IndexConfig, read_rows, search_h5

logger = logging.getLogger(__name__)


def existing_file(path: str | Path | None, retriever: str) -> Path:
    if not path:
        raise ConfigError(f"{retriever} needs a file: pass --retrieval-opt path=FILE")
    path = Path(path).expanduser()
    if not path.is_file():
        raise MissingFileError(path, f"check --retrieval-opt path=... for {retriever}")
    return path


def line_of(path: Path, first: str, second: str) -> int | None:
    """Line number of the first pair line ``first second`` (for error messages)."""
    return next((number for number, fields in content_lines(path) if fields == [first, second]), None)


class PairsFileRetriever:
    """Pairs from an hloc pairs file (e.g. hloc's published Aachen NetVLAD top-50). Its
    names must be the dataset's (so they stay inside its image root); an empty file is an
    error, not a run that localizes nothing."""

    def __init__(self, path: str | None = None):
        self.path = existing_file(path, "pairs-file")
        self._sha256 = file_sha256(self.path)
        self._pairs = list(dict.fromkeys(read_pairs(self.path)))  # drops repeated lines
        if not self._pairs:
            raise InputFileError(
                self.path,
                None,
                "holds no pairs",
                "write one 'query_name database_name' line per pair, or pass the pairs file meant",
            )

    def identity(self) -> dict[str, Any]:
        return {"name": "pairs-file", "sha256": self._sha256}

    def pairs(self, query_names: Sequence[str], db_names: Sequence[str], n: int) -> list[tuple[str, str]]:
        """At most ``n`` pairs per query in file order; every name must be in the dataset."""
        queries, database = set(query_names), set(db_names)
        kept: dict[str, list[str]] = {}
        for query, db in self._pairs:
            for name, valid, role in ((query, queries, "query"), (db, database, "database image")):
                if name not in valid:
                    raise InputFileError(
                        self.path,
                        line_of(self.path, query, db),
                        f"'{name}' is not a {role} of this dataset",
                        f"write {role} names relative to the dataset's image root as the dataset "
                        f"lists them (e.g. '{next(iter(sorted(valid)), '')}'), or use a pairs file "
                        "made for this dataset",
                    )
            ranked = kept.setdefault(query, [])
            if len(ranked) < n:
                ranked.append(db)
        without = [name for name in query_names if name not in kept]
        if without:
            logger.warning(
                "%s has no pairs for %d of %d queries (e.g. %s): they will not be localized",
                self.path,
                len(without),
                len(query_names),
                without[0],
            )
        return [(query, db) for query in query_names for db in kept.get(query, [])]


class DescriptorsRetriever:
    """Top-n pairs from a ready hloc global-descriptors h5 holding queries and database."""

    def __init__(self, path: str | None = None, **index_options: Any):
        self.path = existing_file(path, "descriptors")
        self.index = from_options(IndexConfig, index_options, "--retrieval-opt of descriptors")
        self._sha256 = file_sha256(self.path)
        with open_for_reading(self.path, "global descriptors") as handle:
            first = next(_item_names(handle), None)
            if first is None:
                raise InputFileError(
                    self.path,
                    None,
                    f"holds no '{GLOBAL_DESCRIPTOR}' dataset",
                    "pass an hloc global-descriptors h5 (<image name>/global_descriptor)",
                )
            self.dim = int(handle[first][GLOBAL_DESCRIPTOR].shape[-1])

    def identity(self) -> dict[str, Any]:
        return {"name": "descriptors", "sha256": self._sha256, "dim": self.dim, "index": asdict(self.index)}

    def pairs(self, query_names: Sequence[str], db_names: Sequence[str], n: int) -> list[tuple[str, str]]:
        """The ``n`` best database images per query, in rank order."""
        if not query_names or not db_names:
            return []
        with open_for_reading(self.path, "global descriptors") as handle:
            queries = read_rows(handle, query_names, range(len(query_names)))
        _, indices = search_h5(queries, self.path, db_names, n, self.index)
        return [(query, db_names[i]) for query, row in zip(query_names, indices) for i in row if i >= 0]


def _item_names(handle: h5py.Group) -> Iterator[str]:
    """Names of the groups holding a global descriptor, lazily (the first one is found fast)."""
    stack = [handle]
    while stack:
        group = stack.pop()
        for key, node in group.items():
            if key == GLOBAL_DESCRIPTOR:
                yield group.name.lstrip("/")
            elif hasattr(node, "items"):
                stack.append(node)
