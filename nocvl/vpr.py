"""``nocvl vpr``: place-recognition recall@1/5/10/20 on a VPR dataset.

The descriptors, their cache and the partial divide-and-conquer routing are those of
``nocvl run`` (:meth:`nocvl.pipeline.Pipeline.retrieval`): the same retriever registry,
the same per-image-root cache under ``<output_root>/cache/``. A retrieved database image
is correct when it lies within ``radius_m`` (25 m, inclusive) of the query in UTM.

``<output_root>/<dataset>/<run>/metrics.json``::

    {"kind": "vpr", "dataset": …, "dataset_version": generator version or null, "run": …,
     "created": ISO time, "config": {…},
     "components": {"retrieval": identity[, "db_retrieval": identity]},
     "recall": {"<split>": {"num_queries": n, "recall": {"1": %, "5": %, "10": %, "20": %}}}, …}

Splits are the query conditions (``night``, ``sunset``, ``day`` …) and ``all``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import __version__
from .config import ComponentConfig, canonical
from .datasets.base import Dataset
from .errors import ConfigError
from .evaluate import POSITIVE_RADIUS_M, recall_at, retrieval_positives
from .io.atomic import write_json
from .io.text import write_pairs
from .retrieval.index import IndexConfig
from .pipeline import Pipeline, say, workspace_for, write_jsonl

RECALL_NS = (1, 5, 10, 20)


@dataclass(frozen=True)
class VprConfig:
    dataset: str  # a registered VPR dataset or a folder in the VPR layout
    retrieval: ComponentConfig = ComponentConfig("vlad")
    db_retrieval: ComponentConfig | None = None  # partial divide-and-conquer: the day model
    dataset_options: dict[str, Any] = field(default_factory=dict)
    search: dict[str, Any] = field(default_factory=dict)  # nocvl.retrieval.index.IndexConfig options
    recall_ns: tuple[int, ...] = RECALL_NS
    radius_m: float = POSITIVE_RADIUS_M
    output_root: Path = Path("outputs")
    data_root: Path = Path("datasets")
    run_name: str | None = None
    overwrite: bool = False

    @property
    def num_pairs(self) -> int:
        return max(self.recall_ns)

    def default_run_name(self) -> str:
        name = self.retrieval.name + (f"@db-{self.db_retrieval.name}" if self.db_retrieval else "")
        return name.replace("/", "_").replace(":", "_")


def load_vpr_dataset(name: str, data_root: Path, options: dict[str, Any]) -> Dataset:
    """A registered VPR dataset, or any folder in the VPR layout."""
    from .datasets import DATASETS
    from .datasets.vpr import load_vpr_folder

    if name in DATASETS.names():
        spec = DATASETS.load(name)
        if not hasattr(spec, "load_vpr"):
            raise ConfigError(f"{name} is a localization dataset: run it with `nocvl run --dataset {name}`")
        return spec.load_vpr(data_root, **options)
    path = Path(name.removeprefix("vpr:"))
    if not path.exists():
        vpr_names = [n for n in DATASETS.names() if hasattr(DATASETS.load(n), "load_vpr")]
        raise ConfigError(f"'{name}' is neither a VPR dataset ({', '.join(vpr_names)}) nor a folder")
    return load_vpr_folder(path, query_folders=options.get("query_folders"))


class VprRun(Pipeline):
    """The retrieval half of a :class:`Pipeline`, on a dataset without a 3-D model."""

    def __init__(self, config: VprConfig, log: Callable[[str], None] = say):
        self.config = config  # type: ignore[assignment]  # retrieval() reads retrieval, db_retrieval, num_pairs
        self.log = log
        self.steps = []
        self.search = IndexConfig(**config.search)
        self.dataset = load_vpr_dataset(config.dataset, config.data_root, config.dataset_options)
        self.workspace = workspace_for(self.dataset, config.output_root)
        self.run_dir = config.output_root / self.dataset.name / (config.run_name or config.default_run_name())

    def run(self) -> dict[str, Any]:  # type: ignore[override]
        config, dataset = self.config, self.dataset
        record = {"config": canonical(config), "dataset_root": str(dataset.image_root)}
        self.prepare_run_dir(record)
        pairs, identities, routes = self.retrieval()
        write_pairs(self.run_dir / f"predictions-top{config.num_pairs}.txt", pairs)
        ranked: dict[str, list[str]] = {}
        for query, db in pairs:
            ranked.setdefault(query, []).append(db)
        db_centers = dict(zip(dataset.database, dataset.metadata["database_utm"]))
        query_utm = dict(zip((q.name for q in dataset.queries), dataset.metadata["query_utm"]))
        positives = {q.name: retrieval_positives(query_utm[q.name], ranked.get(q.name, []), db_centers,
                                                 config.radius_m) for q in dataset.queries}
        reachable = has_positive(dataset.metadata["query_utm"], dataset.metadata["database_utm"], config.radius_m)
        write_jsonl(self.run_dir / "logs" / "retrieval.jsonl", [
            {"query": q.name, "condition": q.condition, "retrieved": ranked.get(q.name, []),
             "positive": positives[q.name], "has_positive": bool(ok), "route": routes.get(q.name)}
            for q, ok in zip(dataset.queries, reachable)])
        splits = dataset.conditions + (["all"] if len(dataset.conditions) > 1 else [])
        recall = {}
        for split in splits:
            names = [q.name for q in dataset.queries if split == "all" or q.condition == split]
            recall[split] = {"num_queries": len(names),
                             "recall": recall_at([positives[n] for n in names], config.recall_ns)}
        components = {"retrieval": identities["retrieval"]}
        if identities.get("db_retrieval") is not None:
            components["db_retrieval"] = identities["db_retrieval"]
        metrics = {
            "kind": "vpr", "nocvl_version": __version__, "dataset": dataset.name,
            "dataset_version": dataset.metadata.get("version"), "run": self.run_dir.name,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"), **record,
            "components": components, "recall": recall, "radius_m": config.radius_m,
            "num_database": len(dataset.database),
            "num_queries_without_positive": int((~reachable).sum()),
            "routing": routes or None,
        }
        write_json(self.run_dir / "metrics.json", metrics)
        return metrics


def has_positive(query_utm: np.ndarray, db_utm: np.ndarray, radius: float) -> np.ndarray:
    """Whether any database image lies within ``radius`` of each query (exact 2-D search)."""
    import faiss

    origin = db_utm.mean(axis=0)  # float32 keeps millimetres near the origin, not at 4e6 m
    index = faiss.IndexFlatL2(2)
    index.add(np.ascontiguousarray(db_utm - origin, dtype=np.float32))
    distances, _ = index.search(np.ascontiguousarray(query_utm - origin, dtype=np.float32), 1)
    return np.sqrt(np.maximum(distances[:, 0], 0)) <= radius + 1e-3


def format_recall(metrics: dict[str, Any]) -> str:
    """The recall table printed at the end of ``nocvl vpr``."""
    ns = list(next(iter(metrics["recall"].values()))["recall"])
    lines = [f"{metrics['dataset']} — {metrics['run']}",
             f"{'split':<10} {'queries':>7}  " + "  ".join(f"R@{n:<5}" for n in ns)]
    for split, row in metrics["recall"].items():
        lines.append(f"{split:<10} {row['num_queries']:>7}  " + "  ".join(f"{row['recall'][n]:6.1f}" for n in ns))
    return "\n".join(lines)
