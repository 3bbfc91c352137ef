"""nocvl against the real hloc, end to end, on the same dataset and the same pairs.

Runs hloc (in its own Python, ``--hloc-python``) and ``nocvl run`` in turn, A B A B, with
fresh caches every round, on the synthetic Aachen-layout city: local features of every
image, matches of the covisible database pairs, re-triangulation at the known database
poses, matches of the retrieval pairs, PnP. Both get ONE retrieval pairs file (nocvl's
VLAD top-k, made once by a nocvl run) and the same covisibility pairs (nocvl's
``reference_pairs`` of the dataset's SIFT model, written to a file for hloc).

Per tool and per step it prints wall time, CPU time (user + system) and the resident
memory high-water mark, sampled from ``/proc/<pid>`` when the child logs the end of a step;
the totals come from ``os.wait4`` on the child. Both results files are scored by the same
code (``nocvl.evaluate``) against the dataset's ground truth.

    python benchmarks/bench_vs_hloc.py --hloc-python $HLOC_VENV/bin/python \
        [--rounds 3] [--features sift|disk] [--scale 0.3] [--top 10]

hloc is not on PyPI; docs/performance.md says how to install it. Without it the script
prints one line and exits 0 (as in CI).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from proctree import high_water_mib, tree_usage

# Runs inside hloc's Python: one process, a marker line on stderr after each step.
HLOC_DRIVER = r"""
import copy, json, sys, types
from pathlib import Path

job = json.loads(Path(sys.argv[1]).read_text())


def mark(step):
    print(f"@@step {step}", file=sys.stderr, flush=True)


if job["features"] == "disk":
    # lightglue/__init__ imports its ALIKED module, which imports torchvision at load time;
    # DISK + LightGlue never call it, and PyPI's torchvision breaks beside the CPU torch.
    vision, models = types.ModuleType("torchvision"), types.ModuleType("torchvision.models")
    models.resnet = types.ModuleType("torchvision.models.resnet")
    vision.models = models
    sys.modules.update({"torchvision": vision, "torchvision.models": models,
                        "torchvision.models.resnet": models.resnet})

from hloc import extract_features, localize_sfm, match_features, triangulation

out = Path(job["out"])
features, db_matches, query_matches = out / "features.h5", out / "matches-db.h5", out / "matches-query.h5"
if job["features"] == "sift":
    extraction = copy.deepcopy(extract_features.confs["sift"])
    extraction["model"]["options"] = {"first_octave": 0, "peak_threshold": 0.01,
                                      "max_num_features": job["max_keypoints"]}
    matching = match_features.confs["NN-ratio"]
else:
    extraction = copy.deepcopy(extract_features.confs["disk"])
    extraction["model"]["max_keypoints"] = job["max_keypoints"]
    matching = match_features.confs["disk+lightglue"]
extract_features.main(extraction, Path(job["images"]), image_list=job["names"], feature_path=features)
mark("start-up + extract")
match_features.main(matching, Path(job["db_pairs"]), features, matches=db_matches)
mark("match db pairs")
triangulation.main(out / "sfm", Path(job["model"]), Path(job["images"]), Path(job["db_pairs"]),
                   features, db_matches)
mark("triangulate")
match_features.main(matching, Path(job["query_pairs"]), features, matches=query_matches)
mark("match queries")
localize_sfm.main(out / "sfm", Path(job["query_list"]), Path(job["query_pairs"]), features,
                  query_matches, Path(job["results"]))
mark("localize")
"""

# nocvl's step log lines (their first words) → the step names used for both tools.
# nocvl logs a line as each step ends; imports and the dataset's loading go with the first.
NOCVL_STEPS = {
    "local features": "start-up + extract",
    "database matches": "match db pairs",
    "reference model": "triangulate",
    "query matches": "match queries",
    "localization": "localize",
}
STEPS = ["start-up + extract", "match db pairs", "triangulate", "match queries", "localize", "exit"]


@dataclass
class Sample:
    wall: float  # seconds since the child started
    cpu: float  # user + system seconds of the child and its descendants (loader workers) so far
    rss_hwm_mib: float  # resident-memory high-water mark of the child process (not its workers) so far


@dataclass
class ChildRun:
    wall: float
    cpu: float
    peak_rss_mib: float
    steps: dict[str, Sample] = field(default_factory=dict)  # per step: its own wall and CPU, HWM at its end


def sample(pid: int, start: float) -> Sample | None:
    """None once the process is gone (a live one always has a high-water mark)."""
    hwm = high_water_mib(pid)
    return Sample(time.perf_counter() - start, tree_usage(pid)[1], hwm) if hwm else None


def run_child(command: list[str], log_path: Path, step_of, env: dict[str, str] | None = None) -> ChildRun:
    """Run ``command``; ``step_of(line)`` names the step a stderr line ends, or None."""
    start = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    marks: list[tuple[str, Sample]] = []

    def read() -> None:
        with log_path.open("wb") as log:
            for raw in process.stderr:
                log.write(raw)
                step = step_of(raw.decode(errors="replace").rsplit("\r", 1)[-1].strip())
                if step is not None and (now := sample(process.pid, start)) is not None:
                    marks.append((step, now))

    reader = threading.Thread(target=read)
    reader.start()
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    reader.join()
    wall = time.perf_counter() - start
    if process.returncode != 0:
        sys.exit(f"{command[0]} failed with exit code {process.returncode}; see {log_path}")
    total = Sample(wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024)
    steps, previous = {}, Sample(0.0, 0.0, 0.0)
    for name, now in [*marks, ("exit", total)]:
        steps[name] = Sample(now.wall - previous.wall, now.cpu - previous.cpu, now.rss_hwm_mib)
        previous = now
    return ChildRun(wall, total.cpu, total.rss_hwm_mib, steps)


def nocvl_step(line: str) -> str | None:
    name, _, rest = line.partition(": ")
    if not (rest.startswith("computed") or rest.startswith("cached")):
        return None
    return NOCVL_STEPS.get(name)


def hloc_step(line: str) -> str | None:
    return line[len("@@step ") :] if line.startswith("@@step ") else None


def hloc_missing(python: str | None) -> str | None:
    """Why hloc cannot run here, or None."""
    if not python:
        return "no --hloc-python given (or $HLOC_PYTHON)"
    if not shutil.which(python):
        return f"{python} is not an executable"
    probe = subprocess.run(
        [python, "-c", "import hloc.extract_features, pycolmap"],
        capture_output=True,
        cwd=tempfile.gettempdir(),
        check=False,
    )
    return None if probe.returncode == 0 else f"{python} cannot import hloc"


def top_k_pairs(source: Path, k: int, target: Path) -> Path:
    """The first ``k`` retrieved images per query of a pairs file, in file order."""
    kept: dict[str, list[str]] = {}
    for line in source.read_text().splitlines():
        if line.strip():
            query, db = line.split()
            kept.setdefault(query, [])
            if len(kept[query]) < k:
                kept[query].append(db)
    target.write_text("".join(f"{q} {db}\n" for q, dbs in kept.items() for db in dbs))
    return target


def mean_keypoints(features: Path) -> float:
    """Mean keypoints per image of an hloc-layout features.h5."""
    import h5py

    counts: list[int] = []
    with h5py.File(features, "r") as handle:
        handle.visititems(
            lambda name, item: counts.append(len(item)) if name.endswith("/keypoints") else None
        )
    return sum(counts) / max(len(counts), 1)


def score(results: Path, owners: list[str], dataset) -> dict[str, list[float]]:
    """Success % at nocvl's thresholds per condition, from a results file whose lines belong,
    in order, to the queries ``owners``. hloc's file holds basenames only, and the synthetic
    city's day and night renditions of a pose share one, so a line is tied to its query by
    order, and the names (full, as nocvl writes them, or basenames) are checked."""
    from nocvl.evaluate import pose_errors, success_rates
    from nocvl.io.text import Pose

    text = results.read_text() if results.exists() else ""
    lines = [line.split() for line in text.splitlines() if line.strip()]
    if len(lines) != len(owners) or any(
        f[0] not in (dataset.submission_name(o), Path(o).name) for f, o in zip(lines, owners)
    ):
        sys.exit(f"{results}: its lines are not the expected queries in order")
    poses = {
        owner: Pose.from_qt([float(v) for v in f[1:5]], [float(v) for v in f[5:8]])
        for f, owner in zip(lines, owners)
    }
    by_condition: dict[str, list] = {}
    for query in dataset.queries:
        pose = poses.get(query.name)
        by_condition.setdefault(query.condition, []).append(
            pose_errors(pose, dataset.ground_truth[query.name]) if pose else None
        )
    return {condition: success_rates(errors) for condition, errors in by_condition.items()}


def nocvl_owners(results: Path) -> list[str]:
    """The queries of nocvl's results file, in its order: it names each query in full (as hloc
    does, a failed query has its top retrieved image's pose there and counts as a miss)."""
    return [line.split()[0] for line in results.read_text().splitlines() if line.strip()]


def prepare_inputs(args, work: Path):
    """The dataset, the retrieval and covisibility pairs files, and hloc's query list."""
    import pycolmap

    from nocvl.datasets import load_dataset
    from nocvl.datasets.aachen_layout import find_model_dir
    from nocvl.matching.base import unique_pairs
    from nocvl.sfm.triangulate import reference_pairs

    dataset = load_dataset("synthetic", args.data_root, {"scale": args.scale})
    inputs = work / "inputs"
    inputs.mkdir(parents=True, exist_ok=True)
    retrieval = args.pairs
    if retrieval is None:
        retrieval = work / "vlad" / dataset.name / "vlad" / f"pairs-query-vlad{args.top}.txt"
        if not retrieval.exists():
            print(f"retrieval pairs: one nocvl VLAD run (top {args.top}) ...", flush=True)
            with (work / "vlad.log").open("wb") as log:
                subprocess.run(
                    nocvl_run(args, work / "vlad", "--retrieval", "vlad", "--run-name", "vlad"),
                    check=True,
                    stdout=log,
                    stderr=log,
                )
    query_pairs = top_k_pairs(retrieval, args.top, inputs / f"pairs-query-top{args.top}.txt")
    model_dir = find_model_dir(dataset.reference_model)
    db_pairs = reference_pairs(pycolmap.Reconstruction(str(model_dir)), args.reference_pairs)
    (inputs / "pairs-db-covis.txt").write_text("".join(f"{a} {b}\n" for a, b in db_pairs))
    query_list = inputs / "queries_with_intrinsics.txt"
    query_list.write_text("".join(f"{q.name} {q.camera.to_line()}\n" for q in dataset.queries))
    unique = len(unique_pairs(db_pairs))
    return dataset, model_dir, query_pairs, inputs / "pairs-db-covis.txt", query_list, unique


def hloc_torch_home(work: Path) -> Path:
    """A torch hub folder where hloc's loaders find the already-fetched weights, under their
    own file names (cvg's LightGlue names its file differently from kornia), with no download."""
    import torch

    checkpoints = work / "torch-home" / "hub" / "checkpoints"
    checkpoints.mkdir(parents=True, exist_ok=True)
    source = Path(torch.hub.get_dir()) / "checkpoints"
    for name, target in (
        ("depth-save.pth", "depth-save.pth"),
        ("disk_lightglue_v0-1_arxiv-pth", "disk_lightglue_v0-1_arxiv.pth"),
    ):
        if (source / name).exists() and not (checkpoints / target).exists():
            (checkpoints / target).symlink_to(source / name)
    return work / "torch-home"


def median_runs(runs: list[ChildRun]) -> ChildRun:
    steps = {
        name: Sample(
            *(
                statistics.median(getattr(r.steps[name], f) for r in runs if name in r.steps)
                for f in ("wall", "cpu", "rss_hwm_mib")
            )
        )
        for name in STEPS
        if any(name in r.steps for r in runs)
    }
    return ChildRun(
        statistics.median(r.wall for r in runs),
        statistics.median(r.cpu for r in runs),
        max(r.peak_rss_mib for r in runs),
        steps,
    )


def print_table(hloc: ChildRun, nocvl: ChildRun, rounds: int) -> None:
    print(f"\nmedian of {rounds} round(s); RSS: high-water mark at the step's end (total: max over rounds)")
    print(
        f"{'step':<18} {'hloc wall':>9} {'CPU':>7} {'RSS MiB':>8} | {'nocvl wall':>10} {'CPU':>7} "
        f"{'RSS MiB':>8} | {'speed-up':>8}"
    )
    rows = [(name, hloc.steps.get(name), nocvl.steps.get(name)) for name in STEPS]
    rows.append(
        (
            "total",
            Sample(hloc.wall, hloc.cpu, hloc.peak_rss_mib),
            Sample(nocvl.wall, nocvl.cpu, nocvl.peak_rss_mib),
        )
    )
    for name, a, b in rows:
        blank = f"{'-':>9} {'-':>7} {'-':>8}"
        cells = [
            f"{a.wall:8.1f}s {a.cpu:6.1f}s {a.rss_hwm_mib:8.0f}" if a else blank,
            f"{b.wall:9.1f}s {b.cpu:6.1f}s {b.rss_hwm_mib:8.0f}" if b else " " + blank,
        ]
        ratio = f"{a.wall / b.wall:7.2f}x" if a and b and b.wall > 0 else f"{'-':>8}"
        print(f"{name:<18} {cells[0]} | {cells[1]} | {ratio}")
    print(
        f"throughput nocvl / hloc (wall): {hloc.wall / nocvl.wall:.2f}x; CPU {hloc.cpu / nocvl.cpu:.2f}x; "
        f"peak RSS nocvl / hloc: {nocvl.peak_rss_mib / hloc.peak_rss_mib:.2f}"
    )


def nocvl_run(args: argparse.Namespace, out: Path, *options: str) -> list[str]:
    """``nocvl run`` on the benchmark's city, top-k pairs, outputs under ``out``."""
    return [
        sys.executable, "-m", "nocvl.cli", "run", "--dataset", "synthetic", "--dataset-opt",
        f"scale={args.scale}", "--data-root", str(args.data_root), "--out", str(out), "--pairs-dir",
        str(out / "pairs"), "--num-pairs", str(args.top), "--top-n", str(args.top), *options,
    ]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--hloc-python",
        default=os.environ.get("HLOC_PYTHON"),
        help="python of a venv with hloc and pycolmap 3.13 (default $HLOC_PYTHON)",
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--features", choices=["sift", "disk"], default="sift")
    parser.add_argument("--scale", type=float, default=0.3, help="synthetic city scale")
    parser.add_argument("--data-root", type=Path, default=Path("datasets"))
    parser.add_argument("--top", type=int, default=None, help="retrieved images per query (sift 10, disk 5)")
    parser.add_argument("--reference-pairs", type=int, default=10, help="covisible pairs per database image")
    parser.add_argument("--max-keypoints", type=int, default=2048)
    parser.add_argument("--pairs", type=Path, help="a ready retrieval pairs file (default: nocvl VLAD)")
    parser.add_argument(
        "--nocvl-features",
        help="nocvl's extractor (default: sift-colmap, hloc's own SIFT, for --features sift; disk for disk)",
    )
    parser.add_argument(
        "--nocvl-args", default="", help="more `nocvl run` arguments, e.g. '--executor processes --workers 2'"
    )
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "nocvl-vs-hloc")
    args = parser.parse_args()
    if (why := hloc_missing(args.hloc_python)) is not None:
        print(f"skip: hloc not available ({why}); see docs/performance.md to install it")
        return
    args.top = args.top or (10 if args.features == "sift" else 5)
    work = args.work.resolve()
    args.data_root = args.data_root.resolve()
    dataset, model_dir, query_pairs, db_pairs, query_list, num_db_pairs = prepare_inputs(args, work)
    images = dataset.image_root.resolve()
    names = list(dataset.database) + [q.name for q in dataset.queries]
    print(
        f"dataset {dataset.name} (scale {args.scale}): {len(dataset.database)} database images, "
        f"{len(dataset.queries)} queries; {num_db_pairs} covisibility pairs, "
        f"top-{args.top} retrieval pairs ({query_pairs}); {args.max_keypoints} keypoints at most; "
        f"load average at start {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores"
    )
    if args.features == "sift":
        extractor = args.nocvl_features or "sift-colmap"
        print(
            "hloc: pycolmap SIFT (RootSIFT, first_octave 0, peak_threshold 0.01) + NN-ratio (mutual, ratio 0.8); "
            f"nocvl: {extractor} (RootSIFT) + mnn (mutual; ratio 0.9 unless set here:) {args.nocvl_args}"
        )
        nocvl_components = ["--features", extractor, "--matcher", "mnn"]
    else:
        extractor = args.nocvl_features or "disk"
        print(f"DISK (depth weights) + LightGlue (hloc: cvg's LightGlue; nocvl: {extractor} + kornia's)")
        nocvl_components = ["--features", extractor, "--matcher", "lightglue"]
    nocvl_components += shlex.split(args.nocvl_args)
    hloc_env = {**os.environ, "TORCH_HOME": str(hloc_torch_home(work))}
    runs: dict[str, list[ChildRun]] = {"hloc": [], "nocvl": []}
    scores: dict[str, list[dict[str, list[float]]]] = {"hloc": [], "nocvl": []}
    for round_index in range(args.rounds):
        for tool in ("hloc", "nocvl"):
            out = work / f"{tool}-{args.features}-round{round_index}"
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir(parents=True)
            results = out / "results.txt"
            if tool == "hloc":
                job = {
                    "features": args.features,
                    "max_keypoints": args.max_keypoints,
                    "out": str(out),
                    "images": str(images),
                    "names": names,
                    "model": str(model_dir.resolve()),
                    "db_pairs": str(db_pairs),
                    "query_pairs": str(query_pairs),
                    "query_list": str(query_list),
                    "results": str(results),
                }
                (out / "job.json").write_text(json.dumps(job))
                (out / "driver.py").write_text(HLOC_DRIVER)
                run = run_child(
                    [args.hloc_python, str(out / "driver.py"), str(out / "job.json")],
                    out / "log.txt",
                    hloc_step,
                    hloc_env,
                )
            else:
                run = run_child(
                    nocvl_run(
                        args,
                        out,
                        "--retrieval",
                        "pairs-file",
                        "--retrieval-opt",
                        f"path={query_pairs}",
                        *nocvl_components,
                        "--feature-opt",
                        f"max_keypoints={args.max_keypoints}",
                        "--run-name",
                        "bench",
                    ),  # fmt: skip
                    out / "log.txt",
                    nocvl_step,
                )
                results = out / dataset.name / "bench" / f"results_top{args.top}.txt"
            # hloc writes a pose for every query (the top retrieved image's when PnP fails).
            owners = [q.name for q in dataset.queries] if tool == "hloc" else nocvl_owners(results)
            runs[tool].append(run)
            scores[tool].append(score(results, owners, dataset))
            features = (
                out / "features.h5" if tool == "hloc" else next((out / "cache").glob("*/features-*.h5"))
            )
            print(
                f"round {round_index + 1} {tool}: {run.wall:.1f} s wall, {run.cpu:.1f} s CPU, "
                f"{run.peak_rss_mib:.0f} MiB, {mean_keypoints(features):.0f} keypoints per image; "
                f"success {scores[tool][-1]}",
                flush=True,
            )
    print_table(median_runs(runs["hloc"]), median_runs(runs["nocvl"]), args.rounds)
    from nocvl.evaluate import THRESHOLDS

    head = " / ".join(f"({m}m,{d:g}°)" for m, d in THRESHOLDS)
    print(f"\nsuccess (%) from the top-{args.top}, scored by nocvl.evaluate on each results file: {head}")
    for tool in ("hloc", "nocvl"):
        for condition, rates in scores[tool][-1].items():
            per_round = [s[condition] for s in scores[tool]]
            note = "" if all(r == rates for r in per_round) else f"  (differs between rounds: {per_round})"
            print(f"{tool:<6} {condition:<6} {' / '.join(f'{v:5.1f}' for v in rates)}{note}")
    print(f"load average at end {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
