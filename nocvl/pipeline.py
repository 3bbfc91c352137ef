"""The straight line: dataset → global descriptors → pairs → local features → matches
→ reference model → poses → metrics.

Every step writes a file keyed by the hash of what it depends on, under a per-dataset
cache shared by runs (``<output_root>/cache/<dataset images>/``), and skips work already
in that file, so a second identical run recomputes nothing and an interrupted one resumes.
A run's own outputs go to ``<output_root>/<dataset>/<run>/``.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from . import __version__
from .config import ComponentConfig, RunConfig, canonical, stable_hash
from .datasets import DATASETS
from .datasets.base import Dataset
from .errors import ConfigError
from .evaluate import THRESHOLDS, pose_errors, recall_at, retrieval_positives, success_rates, within
from .features import EXTRACTORS
from .features.base import extract_features
from .io.atomic import write_json, write_text
from .io.h5 import open_for_reading
from .io.text import format_pose_line, write_pairs
from .localize import Localization, ReferenceIndex, localize_query
from .matching import MATCHERS
from .matching.base import keypoints_with_3d, match_pairs
from .retrieval import RETRIEVERS
from .retrieval.base import extract_global_descriptors
from .retrieval.index import IndexConfig
from .retrieval.search import retrieval_pairs
from .sfm.reconstruct import ensure_reference_model
from .sfm.triangulate import TriangulationConfig, reference_pairs, triangulate_reference

RECALL_NS = (1, 5, 10)


def say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


@dataclass
class RunResult:
    run_dir: Path
    metrics: dict[str, Any]
    steps: list[str] = field(default_factory=list)


def load_dataset(name: str, data_root: Path, options: dict[str, Any]) -> Dataset:
    if name.startswith("colmap:"):
        from .datasets.colmap_scene import load_colmap_scene

        return load_colmap_scene(name[len("colmap:"):], data_root)
    return DATASETS.load(name).load(data_root, **options)


def create(registry, component: ComponentConfig):
    factory = registry.load(component.name)
    try:
        return factory(**component.options)
    except TypeError as error:  # an option the component does not take
        if "argument" not in str(error):
            raise
        raise ConfigError(f"{registry.kind} '{component.name}': {error}; check its --*-opt options") from None


def slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def workspace_for(dataset: Dataset, output_root: Path) -> Path:
    """The cache folder shared by every run on the same images."""
    root = dataset.image_root.resolve()
    return output_root / "cache" / f"{slug(root.parent.name)}-{stable_hash(str(root), 8)}"


class Pipeline:
    """One run: builds components from a RunConfig and executes the steps in order."""

    def __init__(self, config: RunConfig, log: Callable[[str], None] = say):
        self.config = config
        self.log = log
        self.steps: list[str] = []
        # Names and options are checked before any dataset is generated or loaded.
        self.extractor = create(EXTRACTORS, config.features)
        self.matcher = create(MATCHERS, config.matcher)
        self.matcher.check_features(self.extractor.identity())
        for retrieval in (config.retrieval, config.db_retrieval):
            if retrieval is not None:
                RETRIEVERS.target(retrieval.name)
        try:
            self.search = IndexConfig(**config.search)
        except TypeError as error:
            raise ConfigError(f"--search-opt: {error}") from None
        self.dataset = load_dataset(config.dataset, config.data_root, config.dataset_options)
        self.workspace = workspace_for(self.dataset, config.output_root)
        self.run_dir = config.output_root / self.dataset.name / (config.run_name or config.default_run_name())

    def step(self, name: str, computed: int, total: int) -> None:
        line = f"{name}: {'cached' if computed == 0 else f'computed {computed} of {total}'}"
        self.steps.append(line)
        self.log(line)

    # -- 1. global descriptors and pairs ------------------------------------------

    def retrieval(self) -> tuple[list[tuple[str, str]], dict[str, Any], dict[str, str]]:
        """(pairs, component identities, route per query)."""
        config, dataset = self.config, self.dataset
        queries = [q.name for q in dataset.queries]
        database = list(dataset.database)
        retriever = create(RETRIEVERS, config.retrieval)
        if hasattr(retriever, "pairs"):  # ready-made pairs (pairs-file, descriptors)
            pairs = retriever.pairs(queries, database, config.num_pairs)
            self.step("retrieval pairs (from file)", 0, len(pairs))
            self.descriptor_files: dict[str, Path] = {}
            return pairs, {"retrieval": retriever.identity(), "db_retrieval": None}, {}
        db_retriever = retriever if config.db_retrieval is None else create(RETRIEVERS, config.db_retrieval)
        if db_retriever.dim != retriever.dim:
            raise ConfigError(
                f"--retrieval {config.retrieval.name} gives {retriever.dim}-d descriptors but "
                f"--db-retrieval {config.db_retrieval.name} gives {db_retriever.dim}-d; partial "
                "divide-and-conquer needs one descriptor space: pick models with the same dim")
        for model in {id(retriever): retriever, id(db_retriever): db_retriever}.values():
            model.prepare(dataset.image_root, database, self.workspace)
        routes: dict[str, str] = {}
        if config.db_retrieval is None:
            query_models = {name: retriever for name in queries}
        else:
            from .retrieval.pdc import route_queries

            decisions = route_queries(dataset.queries, dataset.image_root)
            query_models = {n: retriever if decisions[n].is_night else db_retriever for n in queries}
            routes = {n: (f"night-model {config.retrieval.name}" if decisions[n].is_night else
                          f"day-model {config.db_retrieval.name}")
                      + f" ({decisions[n].source}: {decisions[n].detail})" for n in queries}
            night = sum(decisions[n].is_night for n in queries)
            self.log(f"partial divide-and-conquer: {night} night queries → {config.retrieval.name}, "
                     f"{len(queries) - night} day queries and {len(database)} database images → "
                     f"{config.db_retrieval.name}")
        path_of = {}
        for model in {id(retriever): retriever, id(db_retriever): db_retriever}.values():
            identity = model.identity()
            label = slug(str(identity.get("name", type(model).__name__)))
            path_of[id(model)] = self.workspace / f"global-{label}-{stable_hash(identity)}.h5"
        db_path = path_of[id(db_retriever)]
        # For the manifest; under PDC the day queries' descriptors are in the database's file.
        self.descriptor_files = {"database": db_path, "queries": path_of[id(retriever)]}
        computed = extract_global_descriptors(db_retriever, dataset.image_root, database, db_path,
                                              description="global descriptors (database)")
        for model in {id(m): m for m in query_models.values()}.values():
            names = [n for n in queries if query_models[n] is model]
            computed += extract_global_descriptors(model, dataset.image_root, names, path_of[id(model)],
                                                   description="global descriptors (queries)")
        self.step("global descriptors", computed, len(database) + len(queries))
        pairs = []
        for model in {id(m): m for m in query_models.values()}.values():
            names = [n for n in queries if query_models[n] is model]
            pairs += retrieval_pairs(names, database, path_of[id(model)], db_path, config.num_pairs,
                                     dataset.retrieval_group, self.search)
        order = {name: i for i, name in enumerate(queries)}
        pairs.sort(key=lambda pair: order[pair[0]])  # stable: rank order kept per query
        identities = {"retrieval": retriever.identity(),
                      "db_retrieval": None if config.db_retrieval is None else db_retriever.identity()}
        return pairs, identities, routes

    # -- 2-4. local features, matches, reference model -----------------------------

    def paths(self) -> dict[str, Path]:
        features_id = self.extractor.identity()
        matcher_id = self.matcher.identity()
        pair_key = stable_hash([features_id, matcher_id])
        reference_key = stable_hash([features_id, matcher_id, "covisibility+poses", self.config.reference_pairs,
                                     canonical(TriangulationConfig()), str(self.dataset.reference_model)])
        return {
            "features": self.workspace / f"features-{slug(features_id['name'])}-{stable_hash(features_id)}.h5",
            "matches": self.workspace / f"matches-{slug(features_id['name'])}-{slug(matcher_id['name'])}-{pair_key}.h5",
            "reference_model": self.workspace / f"reference-{slug(features_id['name'])}-{slug(matcher_id['name'])}-{reference_key}",
        }

    def reference_model(self, paths: dict[str, Path]):
        import pycolmap

        from .datasets.aachen_layout import find_model_dir

        if (paths["reference_model"] / "points3D.bin").exists():
            self.step("reference model", 0, 1)
            return pycolmap.Reconstruction(str(paths["reference_model"]))
        original = pycolmap.Reconstruction(str(find_model_dir(self.dataset.reference_model)))
        pairs = reference_pairs(original, self.config.reference_pairs)
        self.step("database matches", match_pairs(self.matcher, paths["features"], pairs, paths["matches"]),
                  len(pairs))
        model = triangulate_reference(original, self.dataset.image_root, paths["features"],
                                      paths["matches"], pairs, paths["reference_model"])
        self.step(f"reference model ({model.num_points3D()} points)", 1, 1)
        return model

    # -- 5-6. localization and evaluation -------------------------------------------

    def run(self) -> RunResult:
        config, dataset = self.config, self.dataset
        record = {"config": canonical(config), "dataset_root": str(dataset.image_root.parent)}
        self.prepare_run_dir(record)
        paths = self.paths()
        # An images-only scene gets its reference model built with the run's features first.
        self.dataset = dataset = ensure_reference_model(
            dataset, self.extractor, self.matcher, paths["features"], paths["matches"], self.workspace, self.log)
        paths = self.paths()  # the reference model's key depends on the dataset's model
        pairs, identities, routes = self.retrieval()
        pairs_name = f"pairs-query-{slug(self.run_dir.name.split('+')[0])}{config.num_pairs}.txt"
        write_pairs(self.run_dir / pairs_name, pairs)
        write_pairs(config.pairs_root / self.dataset.name / pairs_name, pairs)
        identities |= {"features": self.extractor.identity(), "matcher": self.matcher.identity()}
        record["components"] = identities
        names = list(dataset.database) + [q.name for q in dataset.queries]
        self.step("local features", extract_features(self.extractor, dataset.image_root, names,
                                                     paths["features"]), len(names))
        reference = self.reference_model(paths)
        ranked: dict[str, list[str]] = {}
        for query, db in pairs:
            ranked.setdefault(query, []).append(db)
        deepest = max(config.top_n)
        query_pairs = [(q, db) for q, dbs in ranked.items() for db in dbs[:deepest]]
        # Localization-aware matching (a matcher option): only database keypoints with a 3-D point.
        subsets = keypoints_with_3d(reference) if getattr(self.matcher, "db_3d_only", False) else None
        self.step("query matches", match_pairs(self.matcher, paths["features"], query_pairs,
                                               paths["matches"], subsets=subsets), len(query_pairs))
        manifest = {"image_root": str(dataset.image_root.resolve()), "pairs": str(self.run_dir / pairs_name),
                    **{k: str(v.resolve()) for k, v in paths.items()},
                    "global_descriptors": {k: str(v.resolve()) for k, v in self.descriptor_files.items()}}
        write_json(self.run_dir / "manifest.json", manifest)
        # Cached inputs are immutable under their config-hash names, so config + pairs decide.
        run_key = stable_hash([record, manifest, pairs])
        metrics_path = self.run_dir / "metrics.json"
        if metrics_path.exists() and json.loads(metrics_path.read_text()).get("run_key") == run_key:
            self.step("localization", 0, len(dataset.queries))
            return RunResult(self.run_dir, json.loads(metrics_path.read_text()), self.steps)
        localizations = self.localize(reference, paths, ranked)
        metrics = self.evaluate(reference, localizations, ranked, routes, record, run_key)
        write_json(metrics_path, metrics)
        write_text(self.run_dir / "metrics.csv", metrics_csv(metrics))
        return RunResult(self.run_dir, metrics, self.steps)

    def prepare_run_dir(self, record: dict[str, Any]) -> None:
        config_path = self.run_dir / "config.json"
        if self.config.overwrite and self.run_dir.exists():
            shutil.rmtree(self.run_dir)
        if config_path.exists():
            if comparable(json.loads(config_path.read_text())) != comparable(record):
                raise ConfigError(f"{self.run_dir} holds a run with another configuration "
                                  f"(see {config_path}); pass --run-name NAME or --overwrite")
        write_json(config_path, record)

    def localize(self, reference, paths: dict[str, Path], ranked: dict[str, list[str]]
                 ) -> dict[int, dict[str, Localization]]:
        from tqdm import tqdm

        index = ReferenceIndex(reference)
        results: dict[int, dict[str, Localization]] = {}
        with open_for_reading(paths["features"], "local features") as features, \
                open_for_reading(paths["matches"], "matching") as matches:
            for k in self.config.top_n:
                results[k] = {}
                for query in tqdm(self.dataset.queries, desc=f"localize (top-{k})", unit="query", leave=False):
                    results[k][query.name] = localize_query(
                        query, ranked.get(query.name, [])[:k], index, features, matches,
                        self.config.localization)
                lines = "".join(format_pose_line(self.dataset.submission_name(name), loc.pose)
                                for name, loc in results[k].items() if loc.pose is not None)
                write_text(self.run_dir / f"results_top{k}.txt", lines)
        self.step("localization", len(self.dataset.queries) * len(self.config.top_n),
                  len(self.dataset.queries) * len(self.config.top_n))
        return results

    def evaluate(self, reference, localizations: dict[int, dict[str, Localization]],
                 ranked: dict[str, list[str]], routes: dict[str, str], record: dict[str, Any],
                 run_key: str) -> dict[str, Any]:
        dataset, truth = self.dataset, self.dataset.ground_truth or {}
        conditions = {q.name: q.condition for q in dataset.queries}
        splits = [*dataset.conditions, "all"] if len(dataset.conditions) > 1 else [*dataset.conditions]
        members = {s: [q.name for q in dataset.queries if s == "all" or q.condition == s] for s in splits}
        db_centers = {image.name: np.asarray(image.projection_center()) for image in reference.images.values()}
        retrieval_log, positives = [], {}
        for query in dataset.queries:
            retrieved = ranked.get(query.name, [])
            if query.name in truth:
                positives[query.name] = retrieval_positives(truth[query.name].center, retrieved, db_centers)
            retrieval_log.append({"query": query.name, "condition": query.condition, "retrieved": retrieved,
                                  "positive": positives.get(query.name), "route": routes.get(query.name)})
        write_jsonl(self.run_dir / "logs" / "retrieval.jsonl", retrieval_log)
        localization_metrics: dict[str, Any] = {}
        for k, results in localizations.items():
            errors = {n: pose_errors(loc.pose, truth[n]) if loc.localized and n in truth else None
                      for n, loc in results.items()}
            write_jsonl(self.run_dir / "logs" / f"top{k}.jsonl", [
                {"query": n, "condition": conditions[n], "retrieved": loc.retrieved,
                 "num_matches": loc.num_matches, "num_correspondences": loc.num_correspondences,
                 "num_inliers": loc.num_inliers, "time_s": round(loc.time_s, 4), "localized": loc.localized,
                 "position_error_m": errors[n][0] if errors[n] else None,
                 "rotation_error_deg": errors[n][1] if errors[n] else None,
                 "success": [within(errors[n], t) for t in THRESHOLDS] if n in truth else None,
                 "best_db": loc.best_db, "best_pair_inliers": loc.best_pair_inliers}
                for n, loc in results.items()])
            localization_metrics[f"top{k}"] = {
                split: split_summary([errors[n] for n in names if n in truth])
                for split, names in members.items() if any(n in truth for n in names)}
        recall = {split: {"num_queries": len([n for n in names if n in positives]),
                          "recall": recall_at([positives[n] for n in names if n in positives],
                                              [n for n in RECALL_NS if n <= self.config.num_pairs])}
                  for split, names in members.items() if any(n in positives for n in names)}
        return {"kind": "localization", "nocvl_version": __version__, "dataset": dataset.name,
                "dataset_version": dataset.metadata.get("version"), "run": self.run_dir.name,
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "run_key": run_key, **record, "thresholds": [list(t) for t in THRESHOLDS],
                "localization": localization_metrics, "retrieval": recall,
                "routing": {name: route for name, route in routes.items()} or None}


def comparable(record: dict[str, Any]) -> str:
    """Hash of a run record, ignoring options that do not change results."""
    config = {k: v for k, v in record["config"].items() if k != "overwrite"}
    return stable_hash({**record, "config": config})


def split_summary(errors: Sequence[tuple[float, float] | None]) -> dict[str, Any]:
    found = [e for e in errors if e is not None]
    return {"num_queries": len(errors), "success": success_rates(errors),
            "median_position_error_m": float(np.median([e[0] for e in found])) if found else None,
            "median_rotation_error_deg": float(np.median([e[1] for e in found])) if found else None}


def write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    write_text(path, "".join(json.dumps(row) + "\n" for row in rows))


def metrics_csv(metrics: dict[str, Any]) -> str:
    """One row per (top-N, split) of localization success and per split of recall."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["dataset", "run", "kind", "top_n", "split", "num_queries",
                     *[f"success_{m}m_{d}deg" for m, d in THRESHOLDS], "recall@1", "recall@5", "recall@10"])
    for top, splits in metrics["localization"].items():
        for split, row in splits.items():
            writer.writerow([metrics["dataset"], metrics["run"], "localization", top[3:], split,
                             row["num_queries"], *[f"{v:.2f}" for v in row["success"]], "", "", ""])
    for split, row in metrics["retrieval"].items():
        writer.writerow([metrics["dataset"], metrics["run"], "retrieval", "", split, row["num_queries"],
                         "", "", "", *[f"{row['recall'].get(str(n), float('nan')):.2f}" for n in RECALL_NS]])
    return buffer.getvalue()


def localization_by_n(metrics: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """``metrics["localization"]`` items by N: metrics.json is written with sorted keys, so a
    cached run reads them back as text order (top1, top10, top5)."""
    return sorted(metrics["localization"].items(), key=lambda item: int(item[0][3:]))


def format_table(metrics: dict[str, Any]) -> str:
    """The results table printed at the end of a run."""
    head = " / ".join(f"({m}m,{d:g}°)" for m, d in THRESHOLDS)
    lines = [f"{metrics['dataset']} — {metrics['run']}"]
    splits = sorted({s for rows in metrics["localization"].values() for s in rows},
                    key=lambda s: (s == "all", s))
    by_n = localization_by_n(metrics)
    if not splits:
        files = ", ".join(f"results_top{top[3:]}.txt" for top, _ in by_n) or "the results files"
        lines.append(f"no ground truth for {metrics['dataset']}: the poses are in {files} "
                     "(submit them where the dataset has a benchmark server)")
        return "\n".join(lines)
    lines.append(f"{'split':<10} {'queries':>7}  {'':<8} {head}")
    for split in splits:
        for top, rows in by_n:
            if split in rows:
                row = rows[split]
                cells = " / ".join(f"{v:5.1f}" for v in row["success"])
                lines.append(f"{split:<10} {row['num_queries']:>7}  {top:<8} {cells}")
        if split in metrics["retrieval"]:
            recall = sorted(metrics["retrieval"][split]["recall"].items(), key=lambda item: int(item[0]))
            cells = "  ".join(f"R@{n} {v:5.1f}" for n, v in recall)
            lines.append(f"{split:<10} {metrics['retrieval'][split]['num_queries']:>7}  {'recall':<8} {cells}")
    return "\n".join(lines)
