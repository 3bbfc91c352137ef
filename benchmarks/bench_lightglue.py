"""LightGlue pairs per second: kornia's forward, nocvl's runner one pair at a time, and batched.

DISK features of the database images of a synthetic city (generated if missing), matched
over the city's co-visible database pairs. Prints pairs/s of each way, and how far the
matches of each differ from one pair at a time (keypoints whose match differs, the
largest score difference); with ``--compare-device cpu`` also the same pairs on that
device, for a GPU against the CPU.

    python benchmarks/bench_lightglue.py --scale 0.3 --pairs 64 --batch-size 16 --device cuda --compare-device cpu
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from nocvl.datasets.synthetic import dataset_folder
from nocvl.datasets.synthetic.generate import generate
from nocvl.features import EXTRACTORS
from nocvl.images import read_image
from nocvl.io.text import read_pairs
from nocvl.matching import MATCHERS


def kornia_pairs(matcher, pairs) -> list[tuple[np.ndarray, np.ndarray]]:
    """kornia's LightGlue forward, one pair per call, as a user of kornia would run it."""
    import torch

    def inputs(features):
        return {
            "keypoints": torch.from_numpy(features.keypoints)[None].to(matcher.device),
            "descriptors": torch.from_numpy(np.ascontiguousarray(features.descriptors))[None].to(
                matcher.device
            ),
            "image_size": torch.tensor([features.image_size], dtype=torch.float32, device=matcher.device),
        }

    model = matcher.runner().model  # the runner turned kornia's fp16 flash attention off: fp32 throughout
    results = []
    with torch.inference_mode():
        for f0, f1 in pairs:
            out = model({"image0": inputs(f0), "image1": inputs(f1)})
            results.append(
                (out["matches0"][0].cpu().numpy(), out["matching_scores0"][0].float().cpu().numpy())
            )
    return results


def timed(label: str, run, pairs, reference=None):
    run(pairs[:2])  # warm-up: model load, kernels
    synchronize()
    start = time.perf_counter()
    results = run(pairs)
    synchronize()
    seconds = time.perf_counter() - start
    line = f"{label:34s} {len(pairs) / seconds:8.2f} pairs/s  ({seconds:.1f} s)"
    if reference is not None:
        differ = sum(int((a[0] != b[0]).sum()) for a, b in zip(reference, results))
        matched = sum(int((a[0] > -1).sum()) for a in reference)
        score = max(float(np.abs(a[1] - b[1]).max()) for a, b in zip(reference, results))
        line += f"  vs one at a time: {differ} of {matched} matches differ, scores within {score:.1e}"
    print(line, flush=True)
    return results


def synchronize() -> None:
    import torch

    if torch.cuda.is_available():
        torch.cuda.synchronize()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path, default=Path("datasets"))
    parser.add_argument("--scale", type=float, default=0.3, help="of the synthetic city (default 0.3)")
    parser.add_argument("--pairs", type=int, default=64)
    parser.add_argument("--max-keypoints", type=int, default=2048)
    parser.add_argument(
        "--resize-max", type=int, default=1600, help="DISK's input size (default 1600, as hloc)"
    )
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--compare-device", help="also match one pair at a time here (e.g. cpu)")
    args = parser.parse_args()
    root = generate(dataset_folder(args.data_root, args.scale, 0), scale=args.scale, seed=0)
    pairs_by_name = read_pairs(root / "3D-models" / "db_pairs.txt")[: args.pairs]
    names = sorted({name for pair in pairs_by_name for name in pair})
    extractor = EXTRACTORS.load("disk")(
        max_keypoints=args.max_keypoints, resize_max=args.resize_max, device=args.device
    )
    start = time.perf_counter()
    features = dict(zip(names, extractor.extract([read_image(root / "images_upright" / n) for n in names])))
    print(
        f"DISK {args.max_keypoints} keypoints on {args.device}: {len(names)} images in "
        f"{time.perf_counter() - start:.1f} s; {len(pairs_by_name)} pairs; torch threads "
        f"{os.environ.get('NOCVL_THREADS') or os.environ.get('OMP_NUM_THREADS') or 'all cores'}; "
        f"load average {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    pairs = [(features[a], features[b]) for a, b in pairs_by_name]

    def matcher(device: str, batch_size: int):
        built = MATCHERS.load("lightglue")(device=device, batch_size=batch_size)
        built.check_features(extractor.identity())
        return built

    one = matcher(args.device, 1)
    reference = timed(f"runner, one pair at a time ({args.device})", one.match, pairs)
    timed(f"kornia forward, one pair ({args.device})", lambda p: kornia_pairs(one, p), pairs, reference)
    batched = matcher(args.device, args.batch_size)
    timed(f"runner, batch_size={args.batch_size} ({args.device})", batched.match, pairs, reference)
    if args.compare_device:
        other = matcher(args.compare_device, 1)
        timed(f"runner, one pair at a time ({args.compare_device})", other.match, pairs, reference)


if __name__ == "__main__":
    main()
