"""Where one image's SIFT extraction and one pair's mutual NN spend their time.

CPU seconds (``time.process_time``, so a loaded machine inflates them less than wall
time), median of ``--repeats``, on the synthetic city's database images:

- SIFT: OpenCV's (``sift``: its detector alone and the whole ``extract``, with OpenCV on
  1 thread and on every core) against COLMAP's through pycolmap (``sift-colmap``, hloc's
  settings), with the keypoints each keeps per image;
- mutual NN, at each extractor's keypoints: numpy's ``mutual_nn_match`` against the same
  rule in torch (product, top-2 per row, argmax per column over the transposed copy: the
  implementation it replaced), and whether both give the same matches; then K pairs
  sharing their first image matched as one stacked product against K products.

    python benchmarks/bench_sift_mnn.py [--scale 0.3] [--images 12] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from nocvl.datasets import load_dataset
from nocvl.features.sift import ColmapSiftExtractor, SiftExtractor
from nocvl.images import read_image
from nocvl.matching.mnn import mutual_nn_match


def cpu_ms(function, repeats: int, per: int = 1) -> tuple[float, float]:
    """(CPU ms, wall ms) per item, median over ``repeats`` calls that each handle ``per`` items."""
    function()  # warm-up
    cpu, wall = [], []
    for _ in range(repeats):
        start_cpu, start_wall = time.process_time(), time.perf_counter()
        function()
        cpu.append((time.process_time() - start_cpu) * 1e3 / per)
        wall.append((time.perf_counter() - start_wall) * 1e3 / per)
    return statistics.median(cpu), statistics.median(wall)


def torch_mutual_nn(desc0, desc1, ratio: float) -> np.ndarray:
    """The torch implementation mutual_nn_match replaced, for the comparison only."""
    import torch

    similarity = desc0 @ desc1.T
    top_sim, top_idx = similarity.topk(2, dim=1)
    nn01 = top_idx[:, 0]
    keep = similarity.T.contiguous().argmax(dim=1)[nn01] == torch.arange(len(desc0))
    distance = torch.sqrt(torch.clamp(2 - 2 * top_sim, min=0))
    keep &= distance[:, 0] <= ratio * distance[:, 1]
    return torch.where(keep, nn01, torch.full_like(nn01, -1)).numpy().astype(np.int32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=0.3)
    parser.add_argument("--data-root", type=Path, default=Path("datasets"))
    parser.add_argument("--images", type=int, default=12)
    parser.add_argument("--pairs", type=int, default=8, help="pairs stacked into one product")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    import torch

    dataset = load_dataset("synthetic", args.data_root, {"scale": args.scale})
    names = dataset.database[: args.images]
    images = [read_image(dataset.image_root / name, grayscale=True) for name in names]
    print(
        f"{len(images)} images {images[0].shape[1]}x{images[0].shape[0]}, load average "
        f"{' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores, torch "
        f"{torch.get_num_threads()} thread(s); ms per image / pair"
    )
    opencv, colmap = SiftExtractor(), ColmapSiftExtractor()
    cores = cv2.getNumThreads()
    for threads in (1, cores):
        cv2.setNumThreads(threads)
        detect = cpu_ms(
            lambda: [opencv._sift.detectAndCompute(i, None) for i in images], args.repeats, len(images)
        )
        extract = cpu_ms(lambda: opencv.extract(images), args.repeats, len(images))
        print(
            f"sift (OpenCV on {threads} thread(s)): detectAndCompute {detect[0]:6.1f} CPU "
            f"{detect[1]:6.1f} wall | extract {extract[0]:6.1f} CPU {extract[1]:6.1f} wall"
        )
    cv2.setNumThreads(cores)
    extract = cpu_ms(lambda: colmap.extract(images), args.repeats, len(images))
    print(f"sift-colmap (1 thread): extract {extract[0]:6.1f} CPU {extract[1]:6.1f} wall")
    for label, extractor in (("sift", opencv), ("sift-colmap", colmap)):
        features = extractor.extract(images[: args.pairs + 1])
        first, others = features[0].descriptors, [f.descriptors for f in features[1:]]
        mean = np.mean([len(f) for f in features])
        match = cpu_ms(lambda: mutual_nn_match(first, others[0], 0.9, None), args.repeats)
        product = cpu_ms(lambda: first @ others[0].T, args.repeats)
        with torch.inference_mode():
            t_first, t_other = torch.from_numpy(first), torch.from_numpy(others[0])
            reference = cpu_ms(lambda: torch_mutual_nn(t_first, t_other, 0.9), args.repeats)
            same = all(
                (
                    torch_mutual_nn(t_first, torch.from_numpy(o), 0.9)
                    == mutual_nn_match(first, o, 0.9, None)[0]
                ).all()
                for o in others
            )
        stacked = np.concatenate(others)
        one_by_one = cpu_ms(lambda: [first @ o.T for o in others], args.repeats, len(others))
        together = cpu_ms(lambda: first @ stacked.T, args.repeats, len(others))
        print(
            f"mutual NN on {label} ({mean:.0f} keypoints per image), CPU: numpy product {product[0]:5.1f}, "
            f"mutual_nn_match {match[0]:5.1f}; torch (the implementation it replaced) {reference[0]:5.1f}; "
            f"same matches on {len(others)} pairs: {'yes' if same else 'NO'}; {len(others)} products one by one "
            f"{one_by_one[0]:5.1f} per pair, stacked into one {together[0]:5.1f} per pair"
        )


if __name__ == "__main__":
    main()
