"""SuperPoint extraction + LightGlue matching: nocvl beside hloc, same images, pairs and weights.

hloc runs its own ``extract_features.main`` with the ``superpoint_aachen`` recipe (nms_radius 3,
4096 keypoints, 1024 px, grayscale; its default fp16 storage) and ``match_features.main`` with
``superpoint+lightglue`` in the reference venv (through ``reference_checks/superpoint_reference.py``,
which imports hloc, SuperGluePretrainedNetwork and cvg/LightGlue from their snapshots); nocvl runs
its features and matching steps (what ``nocvl run`` calls) with ``--features superpoint
--feature-opt nms_radius=3 max_keypoints=4096 resize_max=1024 --matcher lightglue``. Weights are
the random files of the reference check (``random_state_dict``: informative enough to give
thousands of keypoints and LightGlue matches), images the shared Sacré-Cœur day photos.

Each stage of each tool runs in its own process; printed: seconds per image and per pair (the
stage alone, timed inside the process, model loading included as both tools load per call),
and the peak resident memory of the process (``wait4``'s ``ru_maxrss``: the largest process
of its tree; hloc's data-loader workers are separate processes, nocvl's steps run in one).

    python benchmarks/bench_superpoint_lightglue.py --reference-src REF \\
        --reference-python $REFVENV/bin/python [--images 10] [--pairs 20] [--threads 1] \\
        [--max-keypoints 4096] [--resize-max 1024]

On a 2-core CPU, LightGlue on 4096 × 4096 keypoints took hloc over 2 minutes a pair: run
it there with ``--max-keypoints 1024``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reference_checks.superpoint import image_folder  # noqa: E402

from nocvl.features.superpoint import random_state_dict as superpoint_weights  # noqa: E402
from nocvl.matching.lightglue import random_state_dict as lightglue_weights  # noqa: E402
from nocvl.matching.superglue import random_state_dict as superglue_weights  # noqa: E402

DRIVER = Path(__file__).resolve().parent / "reference_checks" / "superpoint_reference.py"
RECIPE = {"nms_radius": 3, "max_keypoints": 4096, "resize_max": 1024}  # hloc's superpoint_aachen

# nocvl's side of one stage, in its own process: prints {"seconds": ...}.
NOCVL_STAGE = r"""
import json, sys, time
from pathlib import Path
from nocvl.features import EXTRACTORS
from nocvl.matching import MATCHERS
from nocvl.steps.features import extract_features
from nocvl.steps.matches import match_pairs

job = json.loads(Path(sys.argv[1]).read_text())
work = Path(job["work"])
start = time.perf_counter()
if job["stage"] == "extract":
    extractor = EXTRACTORS.load("superpoint")(weights=job["weights"]["superpoint"], device="cpu", **job["recipe"])
    extract_features(extractor, Path(job["images"]), job["names"], work / "nocvl-features.h5")
else:
    matcher = MATCHERS.load("lightglue")(weights=job["weights"]["lightglue"], device="cpu")
    matcher.check_features({"name": "superpoint"})
    pairs = [tuple(line.split()) for line in Path(job["pairs"]).read_text().splitlines()]
    match_pairs(matcher, work / "nocvl-features.h5", pairs, work / "nocvl-matches.h5")
print(json.dumps({"seconds": time.perf_counter() - start}))
"""


def run_measured(command: list[str], env: dict[str, str], log: Path) -> str:
    """Run one child; returns its stdout. ``wait4`` reaps it, so its peak RSS is known."""
    with log.with_suffix(".out").open("w") as out, log.with_suffix(".err").open("w") as err:
        process = subprocess.Popen(command, env=env, stdout=out, stderr=err)
        _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        raise RuntimeError(f"{command[:2]} failed:\n{log.with_suffix('.err').read_text()[-3000:]}")
    PEAKS[str(log)] = usage.ru_maxrss / 1024  # KiB → MiB: the largest process of its tree
    return log.with_suffix(".out").read_text()


PEAKS: dict[str, float] = {}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--reference-src", type=Path, required=True)
    parser.add_argument("--reference-python", type=Path, required=True)
    parser.add_argument("--images", type=int, default=10)
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of both tools")
    parser.add_argument("--max-keypoints", type=int, default=4096, help="superpoint_aachen: 4096")
    parser.add_argument("--resize-max", type=int, default=1024, help="superpoint_aachen: 1024")
    parser.add_argument("--work", type=Path, default=None)
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="nocvl-bench-sp-lg-"))
    work.mkdir(parents=True, exist_ok=True)
    weights = {
        "superpoint": str(work / "superpoint_v1.pth"),
        "superglue": str(work / "superglue_outdoor.pth"),
        "lightglue": str(work / "superpoint_lightglue.pth"),
    }
    torch.save(superpoint_weights(seed=0), weights["superpoint"])
    torch.save(superglue_weights(seed=0), weights["superglue"])
    torch.save(lightglue_weights("superpoint", seed=0), weights["lightglue"])
    images, names = image_folder(work)
    names = [n for n in names if "night" not in n][: args.images]
    pairs = list(itertools.combinations(names, 2))[: args.pairs]
    (work / "pairs.txt").write_text("".join(f"{a} {b}\n" for a, b in pairs))
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "NOCVL_THREADS": str(args.threads)}
    results: dict[tuple[str, str], tuple[float, float]] = {}
    for stage in ("extract", "match"):
        spec = {
            "images": str(images),
            "names": names,
            "pairs": str(work / "pairs.txt"),
            "weights": weights,
            "stages": [stage],
            "recipes": ["superpoint+lightglue"],
            "as_half": True,  # hloc's default
            "threads": args.threads,
            "variants": [
                {
                    "name": "aachen",
                    "model": {"nms_radius": 3, "max_keypoints": args.max_keypoints},
                    "preprocessing": {"resize_max": args.resize_max},
                    "match": True,
                }
            ],
        }
        (work / f"spec-{stage}.json").write_text(json.dumps(spec))
        log = work / f"hloc-{stage}"
        command = [str(args.reference_python), str(DRIVER), str(args.reference_src), str(work)]
        run_measured([*command, str(work / f"spec-{stage}.json")], env, log)
        times = json.loads((work / "hloc-times.json").read_text())
        results[("hloc", stage)] = (next(iter(times.values())), PEAKS[str(log)])
        job = {"stage": stage, "work": str(work), "images": str(images), "names": names,
               "pairs": str(work / "pairs.txt"), "weights": weights,
               "recipe": {**RECIPE, "max_keypoints": args.max_keypoints, "resize_max": args.resize_max}}  # fmt: skip
        (work / f"nocvl-{stage}.json").write_text(json.dumps(job))
        log = work / f"nocvl-{stage}"
        stdout = run_measured(
            [sys.executable, "-c", NOCVL_STAGE, str(work / f"nocvl-{stage}.json")], env, log
        )
        results[("nocvl", stage)] = (json.loads(stdout.strip().splitlines()[-1])["seconds"], PEAKS[str(log)])
    print(
        f"{len(names)} images, {len(pairs)} pairs, nms_radius=3 max_keypoints={args.max_keypoints} "
        f"resize_max={args.resize_max}, {args.threads} torch thread(s) per tool, CPU"
    )
    print("| stage | hloc s/item | nocvl s/item | hloc / nocvl | hloc peak MiB | nocvl peak MiB |")
    print("| --- | --- | --- | --- | --- | --- |")
    for stage, count, unit in (("extract", len(names), "image"), ("match", len(pairs), "pair")):
        (h_s, h_m), (n_s, n_m) = results[("hloc", stage)], results[("nocvl", stage)]
        print(
            f"| {stage} (per {unit}) | {h_s / count:.2f} | {n_s / count:.2f} | {h_s / n_s:.2f} | {h_m:.0f} | {n_m:.0f} |"
        )


if __name__ == "__main__":
    main()
