"""LightGlue in one process against the executor's worker processes: the same pairs, side by side.

The matching step (``nocvl.steps.matches.match_pairs``) matches the same pairs of the
synthetic city's database (DISK or XFeat features, extracted once into ``--cache``) each
way, in a fresh child process whose process tree is sampled for its resident memory:

    one        --executor local (one process, torch on every core)
    executor   --executor processes --workers 2 (each worker with cores // 2 torch threads)

The commit that added this file (``git log --diff-filter=A -- benchmarks/bench_lightglue_pool.py``)
also ran LightGlue's own process pool (its ``workers`` option, since removed: the executor
matched as fast; docs/performance.md, "LightGlue's own process pool", has the figures):
check that commit out to measure the pool again.

Every configuration runs ``--rounds`` times, the order rotated each round (a machine shared
with other jobs drifts), and its matches are compared with the first run's, array by array.
Prints the load average, the threads each way gets, and one Markdown row per configuration:
wall seconds of match_pairs (model load and worker start included), pairs/s, CPU seconds and
peak RSS of the process tree, each as the median and range over the rounds, and whether the
matches are identical.

    nice -n 5 python benchmarks/bench_lightglue_pool.py --data-root datasets --pairs 384 --rounds 2
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
from proctree import PeakSampler

# Configuration → (executor kind, executor workers, LightGlue options).
WAYS = {"one": ("local", 1, {}), "executor": ("processes", 2, {})}
THREAD_VARIABLES = ("NOCVL_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def prepare(args: argparse.Namespace) -> tuple[Path, Path]:
    """The features of every image in the first ``--pairs`` database pairs, and those pairs."""
    from nocvl.datasets.synthetic import dataset_folder
    from nocvl.datasets.synthetic.generate import generate
    from nocvl.features import EXTRACTORS
    from nocvl.io.text import read_pairs
    from nocvl.steps.features import extract_features

    root = generate(dataset_folder(args.data_root, args.scale, 0), scale=args.scale, seed=0)
    pairs = read_pairs(root / "3D-models" / "db_pairs.txt")[: args.pairs]
    args.cache.mkdir(parents=True, exist_ok=True)
    pairs_file = args.cache / f"pairs-{len(pairs)}.txt"
    pairs_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    features = args.cache / f"{args.features}-{args.max_keypoints}.h5"
    extractor = EXTRACTORS.load(args.features)(max_keypoints=args.max_keypoints, device="cpu")
    names = sorted({name for pair in pairs for name in pair})
    start = time.perf_counter()
    done = extract_features(extractor, root / "images_upright", names, features)
    print(
        f"{args.features} {args.max_keypoints} keypoints: {done.computed} of {done.total} images "
        f"extracted in {time.perf_counter() - start:.0f} s; {len(pairs)} pairs",
        flush=True,
    )
    return features, pairs_file


def child(args: argparse.Namespace) -> None:
    """One configuration: match_pairs into ``--output``; prints its wall seconds and the pairs it matched as JSON."""
    from nocvl.config import ComponentConfig
    from nocvl.executors import ExecutorConfig, open_executor
    from nocvl.io.text import read_pairs
    from nocvl.steps.components import Component
    from nocvl.steps.matches import match_pairs

    kind, workers, options = WAYS[args.child]
    matcher = Component("matcher", ComponentConfig("lightglue", {"features": args.preset, **options}))
    pairs = read_pairs(args.pairs_file)
    start = time.perf_counter()
    with open_executor(ExecutorConfig(kind, workers=workers)) as executor:
        done = match_pairs(matcher, args.features_file, pairs, args.output, executor)
    print(json.dumps({"seconds": time.perf_counter() - start, "computed": done.computed}))


def matches_of(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    found: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    with h5py.File(path, "r") as handle:
        handle.visititems(
            lambda key, item: (
                found.__setitem__(key, (item["matches0"][()], item["matching_scores0"][()]))
                if isinstance(item, h5py.Group) and "matches0" in item
                else None
            )
        )
    return found


def identical(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        np.array_equal(a[k][0], b[k][0]) and np.array_equal(a[k][1], b[k][1]) for k in a
    )


def run_way(way: str, output: Path, features: Path, pairs_file: Path, preset: str) -> dict:
    """One child run from scratch: its wall seconds, the tree's CPU seconds and peak resident MiB."""
    output.unlink(missing_ok=True)
    shutil.rmtree(output.with_name(output.name + ".shards"), ignore_errors=True)  # a killed run's
    env = {key: value for key, value in os.environ.items() if key not in THREAD_VARIABLES}
    command = [sys.executable, __file__, "--child", way, "--preset", preset]
    command += ["--features-file", str(features), "--pairs-file", str(pairs_file), "--output", str(output)]
    load = os.getloadavg()[0]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    sampler = PeakSampler(process.pid)
    assert process.stdout is not None
    printed = process.stdout.read()
    _, status, usage = os.wait4(process.pid, 0)
    sampler.stop()
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"{way} failed: {' '.join(command)}")
    result = json.loads(printed.strip().splitlines()[-1])
    if result["computed"] != len(pairs_file.read_text().splitlines()):
        sys.exit(f"{way} matched {result['computed']} pairs, not all of {pairs_file}")
    return {
        "seconds": result["seconds"],
        "cpu_seconds": usage.ru_utime + usage.ru_stime,
        "peak_mib": sampler.peak,
        "load": load,
    }


def spread(values: list[float], digits: int) -> str:
    """The median, and the range over the rounds."""
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{statistics.median(values):.{digits}f} ({min(values):.{digits}f}–{max(values):.{digits}f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path, default=Path("datasets"))
    parser.add_argument("--scale", type=float, default=1.0, help="of the synthetic city (default 1.0)")
    parser.add_argument("--features", choices=("disk", "xfeat"), default="disk")
    parser.add_argument("--max-keypoints", type=int, default=1024)
    parser.add_argument(
        "--pairs", type=int, default=384, help="a multiple of 128 fills 2 workers' 64-pair shards"
    )
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--ways", nargs="+", choices=list(WAYS), default=list(WAYS))
    parser.add_argument("--cache", type=Path, default=Path("/tmp/nocvl-bench-lightglue-pool"))
    parser.add_argument("--child", choices=list(WAYS), help=argparse.SUPPRESS)
    parser.add_argument("--preset", help=argparse.SUPPRESS)
    parser.add_argument("--features-file", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--pairs-file", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--output", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args)
    features, pairs_file = prepare(args)
    pairs = len(pairs_file.read_text().splitlines())
    print(
        f"{os.cpu_count()} cores; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
        f"{', '.join(f'{v}={os.environ[v]}' for v in THREAD_VARIABLES if v in os.environ) or 'no thread variables'} "
        "(children run without them: one gives torch every core, executor each worker cores // 2)",
        flush=True,
    )
    runs: dict[str, list[dict]] = {way: [] for way in args.ways}
    reference = None
    for round_index in range(args.rounds):
        shift = round_index % len(args.ways)
        for way in args.ways[shift:] + args.ways[:shift]:
            output = args.cache / f"matches-{way}-{round_index}.h5"
            measured = run_way(way, output, features, pairs_file, args.features)
            found = matches_of(output)
            reference = reference if reference is not None else found
            measured["identical"] = identical(found, reference)
            runs[way].append(measured)
            print(f"round {round_index + 1} {way}: {json.dumps(measured)}", flush=True)
    print("\n| way | wall s | pairs/s | CPU s | peak RSS MiB | load at start | matches identical |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for way, measured in runs.items():
        seconds = [m["seconds"] for m in measured]
        print(
            f"| {way} | {spread(seconds, 1)} | {spread([pairs / s for s in seconds], 2)} | "
            f"{spread([m['cpu_seconds'] for m in measured], 0)} | {spread([m['peak_mib'] for m in measured], 0)} | "
            f"{spread([m['load'] for m in measured], 1)} | {'yes' if all(m['identical'] for m in measured) else 'NO'} |"
        )
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
