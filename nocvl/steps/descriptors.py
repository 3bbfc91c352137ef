"""Step: global descriptors of the database and the queries → global-<retriever>.h5.

With partial divide-and-conquer (``--db-retrieval``, NocPlace), night queries are encoded
by the night model and the database and day queries by the day model, whose descriptors
share one space; see :mod:`nocvl.retrieval.pdc` for how a query is routed. With query
translation (:mod:`nocvl.steps.translation`) the night queries are described from their
day-style translations, into a file of their own (keyed by the translator too).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..config import ComponentConfig
from ..datasets.base import Dataset
from ..errors import ConfigError
from ..executors import Executor
from ..images import chunks, iter_images
from ..io.h5 import GLOBAL_DESCRIPTOR
from ..retrieval.base import GlobalRetriever, PairsProvider, StoredFeaturesRetriever
from ..retrieval.index import IndexConfig
from ..workspace import Workspace
from .base import StepResult, fill_h5, not_stored
from .components import Component, create
from .features import extract_features
from .translation import TranslatedQueries

logger = logging.getLogger(__name__)

IMAGES_PER_SHARD = 32
IMAGES_PER_CALL = 8


class ImageDescriber(Protocol):
    """What describing images needs of a model already prepared: a
    :class:`~nocvl.retrieval.base.GlobalRetriever` after ``prepare``, or a network being
    trained (:class:`~nocvl.training.train.Encoder`)."""

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        """(B, dim) float32, each row of unit L2 norm; images are RGB uint8 (H, W, 3)."""


@dataclass
class DescribeTask:
    """Describe a shard of images; returns ``[(name, {"global_descriptor": (dim,) float32}), …]``.

    A worker builds its own model and re-runs ``prepare`` on ``database`` (which reads
    what the driver learned and cached under ``workdir``, e.g. a VLAD vocabulary)."""

    retriever: Component
    image_root: Path
    database: list[str] = field(default_factory=list)
    workdir: Path | None = None
    batch_size: int = IMAGES_PER_CALL
    features: Path | None = None  # the stored local features of a StoredFeaturesRetriever
    files: dict[str, Path] = field(default_factory=dict)  # name → file read instead (a translation)

    def setup(self) -> ImageDescriber:
        if self.retriever.instance is not None:
            return self.retriever.instance
        model = self.retriever.build()
        if self.features is not None:
            model.use_features(self.features)
        if self.workdir is not None:
            model.prepare(self.image_root, self.database, self.workdir)
        return model

    def run(self, model: ImageDescriber, names: list[str]) -> list[tuple[str, dict[str, np.ndarray]]]:
        if isinstance(model, StoredFeaturesRetriever):
            return [
                (name, {GLOBAL_DESCRIPTOR: d.astype(np.float32)}) for name, d in model.describe_stored(names)
            ]
        results = []
        sources = [str(self.files.get(name, name)) for name in names]  # an absolute path replaces root / name
        images = (image for _, image in iter_images(self.image_root, sources))
        for batch in chunks(zip(names, images), self.batch_size):
            descriptors = model.describe([image for _, image in batch])
            results += [
                (name, {GLOBAL_DESCRIPTOR: d.astype(np.float32)}) for (name, _), d in zip(batch, descriptors)
            ]
        return results


def extract_global_descriptors(
    retriever: ImageDescriber | DescribeTask,
    image_root: Path,
    names: Iterable[str],
    output: Path,
    executor: Executor | None = None,
    description: str = "global descriptors",
    batch_size: int = IMAGES_PER_CALL,
) -> StepResult:
    """Add to ``output`` the descriptors of every image in ``names`` not yet in it.
    ``retriever``: a prepared model (in-process), or a task that workers can rebuild."""
    task = (
        retriever
        if isinstance(retriever, DescribeTask)
        else DescribeTask(Component("retrieval", None, retriever), Path(image_root), batch_size=batch_size)
    )
    unique, pending = not_stored(list(names))
    return fill_h5(
        output, GLOBAL_DESCRIPTOR, unique, pending, task, IMAGES_PER_SHARD, executor, description, "img"
    )


@dataclass(frozen=True)
class Retrieval:
    """The run's retrievers, built and checked before any dataset is loaded: ``retriever``
    describes every image, or with ``db_retriever`` (partial divide-and-conquer, NocPlace) only
    the night queries; ``search``: how the database is searched (:mod:`nocvl.retrieval.index`)."""

    retriever: Component
    db_retriever: Component | None
    search: IndexConfig

    @classmethod
    def create(
        cls, retrieval: ComponentConfig, db_retrieval: ComponentConfig | None, search: IndexConfig
    ) -> Retrieval:
        day = (
            None
            if db_retrieval is None
            else Component("retrieval", db_retrieval, create("retrieval", db_retrieval))
        )
        return cls(Component("retrieval", retrieval, create("retrieval", retrieval)), day, search)

    @property
    def model(self) -> Any:
        """The ``--retrieval`` model: a :class:`~nocvl.retrieval.base.GlobalRetriever`, or a
        :class:`~nocvl.retrieval.base.PairsProvider` that needs no descriptors."""
        return self.retriever.instance

    def identities(self, descriptors: Descriptors | None) -> dict[str, Any]:
        """What the retrieved pairs depend on: the descriptors' models (and translator), or the
        retriever itself when it gives pairs without descriptors."""
        return descriptors.identities if descriptors is not None else {"retrieval": self.model.identity()}

    @property
    def describes_images(self) -> bool:
        """Whether the model reads the images themselves (not ready pairs, descriptors or
        stored local features): what query translation needs."""
        return not isinstance(self.model, (PairsProvider, StoredFeaturesRetriever))


@dataclass(frozen=True)
class Descriptors(StepResult):
    """Where each image's global descriptor is, and which model made it; ``path``: the
    database's file."""

    queries: dict[str, Path]  # query name → the file holding its descriptor
    identities: dict[str, Any]  # {"retrieval": …, "db_retrieval": … or None}
    routes: dict[str, str] = field(default_factory=dict)  # PDC: query → model and why

    @property
    def database(self) -> Path:
        return self.path

    def files(self) -> dict[str, str]:
        """For the run's manifest: the database file and the (night) query file."""
        query_files = sorted({str(path.resolve()) for path in self.queries.values()})
        return {"database": str(self.database.resolve()), "queries": query_files[-1] if query_files else ""}


def stored_features(
    model: StoredFeaturesRetriever, dataset: Dataset, workspace: Workspace, executor: Executor | None
) -> Path:
    """Extract every image of the dataset into the cache file of the retriever's extractor
    (the very file the local-features step uses for the same extractor) and point the
    retriever at it."""
    path = workspace.features(model.extractor.identity())
    names = dataset.image_names
    extract_features(
        Component("features", model.features_config, model.extractor),
        dataset.image_root,
        names,
        path,
        executor,
    )
    model.use_features(path)
    return path


def check_same_space(
    retrieval: Component,
    db_retrieval: Component,
    model: GlobalRetriever,
    db_model: GlobalRetriever,
) -> None:
    if model.dim != db_model.dim:
        raise ConfigError(
            f"--retrieval {retrieval.name} gives {model.dim}-d descriptors but --db-retrieval "
            f"{db_retrieval.name} gives {db_model.dim}-d; partial divide-and-conquer needs one "
            "descriptor space: pick models with the same dim"
        )


def global_descriptors(
    dataset: Dataset,
    translated: TranslatedQueries | None,
    retrieval: Retrieval,
    workspace: Workspace,
    executor: Executor | None = None,
) -> Descriptors | None:
    """Step: descriptors of the database and every query; None when the retriever gives pairs
    directly (:class:`~nocvl.retrieval.base.PairsProvider`: a pairs file, ready descriptors).
    ``translated``: the night queries' translations, described instead of the originals."""
    model = retrieval.model
    if isinstance(model, PairsProvider):
        return None
    day = retrieval.db_retriever or retrieval.retriever
    db_model = day.instance
    if retrieval.db_retriever is not None:
        check_same_space(retrieval.retriever, retrieval.db_retriever, model, db_model)
    database = list(dataset.database)
    queries = [q.name for q in dataset.queries]
    components = {"night": retrieval.retriever, "day": day}
    models = {which: component.instance for which, component in components.items()}
    features: dict[str, Path | None] = {"night": None, "day": None}
    for which in dict.fromkeys(("day", "night") if db_model is not model else ("day",)):
        if isinstance(models[which], StoredFeaturesRetriever):
            features[which] = stored_features(models[which], dataset, workspace, executor)
        models[which].prepare(dataset.image_root, database, workspace.root)
    if db_model is model:
        features["night"] = features["day"]
    route_of, routes = route(dataset, retrieval)
    paths = {which: workspace.global_descriptors(models[which].identity()) for which in models}

    def task(which: str, files: dict[str, Path]) -> DescribeTask:
        return DescribeTask(
            components[which],
            dataset.image_root,
            database,
            workspace.root,
            features=features[which],
            files=files,
        )

    computed = extract_global_descriptors(
        task("day", {}), dataset.image_root, database, paths["day"], executor, "global descriptors (database)"
    ).computed
    sources: list[tuple[dict[str, Path], dict[str, Any] | None]] = [({}, None)]  # (files, translator)
    if translated is not None:
        sources.append((translated.files, translated.identity))
    translations = translated.files if translated is not None else {}
    query_files: dict[str, Path] = {}
    for which in ("day", "night"):
        for files, translator in sources:
            names = [
                n for n in queries if route_of[n] == which and (n in translations) == (translator is not None)
            ]
            if names:
                path = workspace.global_descriptors(models[which].identity(), translator)
                computed += extract_global_descriptors(
                    task(which, files),
                    dataset.image_root,
                    names,
                    path,
                    executor,
                    "global descriptors (queries)",
                ).computed
                query_files.update(dict.fromkeys(names, path))
    identities = {
        "retrieval": model.identity(),
        "db_retrieval": None if retrieval.db_retriever is None else db_model.identity(),
        **({"query_translation": translated.identity} if translated is not None else {}),
    }
    return Descriptors(
        paths["day"],
        computed,
        len(database) + len(queries),
        queries={n: query_files[n] for n in queries},
        identities=identities,
        routes=routes,
    )


def route(dataset: Dataset, retrieval: Retrieval) -> tuple[dict[str, str], dict[str, str]]:
    """(query → "night" or "day": the model that describes it, query → that model and why).
    Without ``--db-retrieval`` every query is "day": the one model describes it all."""
    queries = [q.name for q in dataset.queries]
    if retrieval.db_retriever is None:
        return {name: "day" for name in queries}, {}
    from ..retrieval.pdc import route_queries

    night_model, day_model = retrieval.retriever.name, retrieval.db_retriever.name
    decisions = route_queries(dataset.queries, dataset.image_root)
    route_of = {n: "night" if decisions[n].is_night else "day" for n in queries}
    routes = {
        n: (f"night-model {night_model}" if route_of[n] == "night" else f"day-model {day_model}")
        + f" ({decisions[n].source}: {decisions[n].detail})"
        for n in queries
    }
    night = sum(r == "night" for r in route_of.values())
    logger.info(
        "partial divide-and-conquer: %d night queries → %s, %d day queries and %d database images → %s",
        night,
        night_model,
        len(queries) - night,
        len(dataset.database),
        day_model,
    )
    return route_of, routes


def names_by_file(queries: Sequence[str], files: dict[str, Path]) -> dict[Path, list[str]]:
    grouped: dict[Path, list[str]] = {}
    for name in queries:
        grouped.setdefault(files[name], []).append(name)
    return grouped
