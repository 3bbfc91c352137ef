"""Local features and matching speed on this CPU: seconds per image, per pair, per query.

1. Extraction: seconds per image for sift, disk, aliked-n16 and xfeat with the image's
   long side at each ``--sizes`` (640 → 640×480, 1024 → 1024×768 for a 4:3 photo).
2. Matching: seconds per pair for sift+mnn, sift+adalam, disk+lightglue, disk+adalam,
   aliked-n16+lightglue and xfeat+lightglue (LighterGlue), on a real night ↔ day pair,
   since LightGlue's early stopping and pruning depend on what the images share.
3. DISK+LightGlue at 1024 px with hloc's 5000 keypoints and with 2048, next to an
   hloc-style run of the same model: cvg/LightGlue (which hloc calls) computes CPU
   cross-attention as an explicit similarity matrix and two softmaxes, where kornia uses
   two fused ``scaled_dot_product_attention`` calls; the baseline swaps that in.
4. End to end per query: one query extraction plus matching against every day photo
   (database features precomputed, as in a run), measured; and the same extrapolated to
   the pipeline's 50 retrieval pairs.

Images: ``../shared/data/sacre_coeur`` (night.jpg against the 10 day photos); without it,
textured stand-ins. Each figure is the best of ``--repeats`` runs after a warm-up. Thread
count: every core, or ``NOCVL_THREADS``; on a CPU other processes keep busy, compare
``NOCVL_THREADS=1`` (see :func:`nocvl.features.learned.configure_torch_threads`).

    python benchmarks/bench_local_features.py [--sizes 640,1024] [--repeats 2] [--skip-hloc]
"""

from __future__ import annotations

import argparse
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np
import torch

from nocvl import weights
from nocvl.features import EXTRACTORS
from nocvl.features.base import LocalFeatures
from nocvl.features.learned import configure_torch_threads
from nocvl.images import read_image
from nocvl.matching import MATCHERS

SACRE_COEUR = Path(__file__).resolve().parents[2] / "shared" / "data" / "sacre_coeur"
COMBINATIONS = [("sift", "mnn"), ("sift", "adalam"), ("disk", "lightglue"), ("disk", "adalam"),
                ("aliked-n16", "lightglue"), ("xfeat", "lightglue")]


def timed(function: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Best wall time of ``repeats`` calls after one warm-up call, and the result."""
    result = function()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def load_images() -> tuple[np.ndarray, list[np.ndarray], str]:
    """(query, database images, where they came from); the first database image overlaps most."""
    if SACRE_COEUR.exists():
        day = sorted((SACRE_COEUR / "mapping").glob("*.jpg"))
        return read_image(SACRE_COEUR / "query" / "night.jpg"), [read_image(p) for p in day], str(SACRE_COEUR)
    rng = np.random.default_rng(0)
    base = np.full((1536, 2048, 3), 110, np.uint8)
    for _ in range(3000):
        x, y = int(rng.integers(0, 2048)), int(rng.integers(0, 1536))
        cv2.circle(base, (x, y), int(rng.integers(3, 30)), tuple(int(v) for v in rng.integers(0, 255, 3)), -1)
    warps = [cv2.warpAffine(base, cv2.getRotationMatrix2D((1024, 768), 5 * k, 1 - 0.03 * k), (2048, 1536))
             for k in range(1, 6)]
    return base, warps, "textured stand-ins (shared data absent)"


def as_input(image: np.ndarray, grayscale: bool) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if grayscale else image


@dataclass
class Extracted:
    extractor: object
    seconds_per_image: float  # the query's, best of the repeats
    query: LocalFeatures
    database: list[LocalFeatures]


class Bench:
    def __init__(self, query: np.ndarray, database: list[np.ndarray], repeats: int):
        self.query_image, self.database_images, self.repeats = query, database, repeats
        self._extracted: dict[tuple[str, int, int | None], Extracted] = {}

    def features(self, name: str, size: int, max_keypoints: int | None = None) -> Extracted:
        key = (name, size, max_keypoints)
        if key not in self._extracted:
            options = {"resize_max": size, **({"max_keypoints": max_keypoints} if max_keypoints else {})}
            extractor = EXTRACTORS.load(name)(**options)
            image = as_input(self.query_image, extractor.grayscale)
            seconds, (query,) = timed(lambda: extractor.extract([image]), self.repeats)
            database = [extractor.extract([as_input(d, extractor.grayscale)])[0] for d in self.database_images]
            self._extracted[key] = Extracted(extractor, seconds, query, database)
        return self._extracted[key]

    def matcher(self, name: str, extracted: Extracted) -> object:
        matcher = MATCHERS.load(name)()
        matcher.check_features(extracted.extractor.identity())
        return matcher

    def pair(self, matcher, extracted: Extracted) -> tuple[float, int]:
        """Seconds and matches for the query against the most overlapping database image."""
        pair = [(extracted.query, extracted.database[0])]
        seconds, result = timed(lambda: matcher.match(pair), self.repeats)
        return seconds, int((result[0][0] > -1).sum())


@contextmanager
def hloc_style_cross_attention() -> Iterator[None]:
    """cvg/LightGlue's CPU cross-attention: one explicit similarity, two softmaxes."""
    from kornia.feature.lightglue import CrossBlock

    original = CrossBlock.forward

    def forward(self, x0, x1, mask=None):
        qk0, qk1 = self.to_qk(x0), self.to_qk(x1)
        v0, v1 = self.to_v(x0), self.to_v(x1)
        qk0, qk1, v0, v1 = (t.unflatten(-1, (self.heads, -1)).transpose(1, 2) for t in (qk0, qk1, v0, v1))
        scale = qk0.shape[-1] ** -0.25
        sim = torch.einsum("bhid,bhjd->bhij", qk0 * scale, qk1 * scale)
        attn01 = torch.softmax(sim, dim=-1)
        attn10 = torch.softmax(sim.transpose(-2, -1).contiguous(), dim=-1)
        m0 = torch.einsum("bhij,bhjd->bhid", attn01, v1)
        m1 = torch.einsum("bhji,bhjd->bhid", attn10.transpose(-2, -1), v0)
        m0, m1 = (self.to_out(t.transpose(1, 2).flatten(start_dim=-2)) for t in (m0, m1))
        return x0 + self.ffn(torch.cat([x0, m0], -1)), x1 + self.ffn(torch.cat([x1, m1], -1))

    CrossBlock.forward = forward
    try:
        yield
    finally:
        CrossBlock.forward = original


def bench_extraction_and_matching(bench: Bench, sizes: list[int]) -> None:
    print(f"\n== extraction (s/image) and matching (s/pair), best of {bench.repeats}")
    print(f"{'features':<11} {'matcher':<10} {'size':>5} {'keypoints':>9} {'s/image':>8} {'s/pair':>8} {'matches':>8}")
    for size in sizes:
        for features, matcher_name in COMBINATIONS:
            extracted = bench.features(features, size)
            seconds, matches = bench.pair(bench.matcher(matcher_name, extracted), extracted)
            print(f"{features:<11} {matcher_name:<10} {size:>5} {len(extracted.query):>9} "
                  f"{extracted.seconds_per_image:>8.3f} {seconds:>8.3f} {matches:>8}")


def bench_disk_lightglue(bench: Bench, skip_hloc: bool) -> None:
    print(f"\n== DISK + LightGlue at 1024 px, s/pair (best of {bench.repeats})")
    for max_keypoints in (5000, 2048):
        extracted = bench.features("disk", 1024, max_keypoints)
        matcher = bench.matcher("lightglue", extracted)
        ours, matches = bench.pair(matcher, extracted)
        line = (f"  max {max_keypoints} keypoints ({len(extracted.query)}/{len(extracted.database[0])}): "
                f"nocvl {ours:.2f} s/pair, {matches} matches")
        if not skip_hloc:
            with hloc_style_cross_attention():
                hloc, hloc_matches = bench.pair(matcher, extracted)
            line += f"; hloc-style {hloc:.2f} s/pair, {hloc_matches} matches: nocvl {hloc / ours:.2f}x faster"
        print(line)


def bench_end_to_end(bench: Bench, size: int) -> None:
    count = len(bench.database_images)
    print(f"\n== end to end per query at {size} px: extract the query, match {count} database images")
    for features, matcher_name in COMBINATIONS:
        extracted = bench.features(features, size)
        matcher = bench.matcher(matcher_name, extracted)
        image = as_input(bench.query_image, extracted.extractor.grayscale)

        def one_query() -> None:
            (query,) = extracted.extractor.extract([image])
            matcher.match([(query, other) for other in extracted.database])

        seconds, _ = timed(one_query, 1)
        extrapolated = seconds + (seconds - extracted.seconds_per_image) / count * (50 - count)
        print(f"  {features}+{matcher_name}: {seconds:.2f} s/query measured; "
              f"~{extrapolated:.1f} s/query extrapolated to 50 pairs")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="640,1024")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--skip-hloc", action="store_true", help="skip the hloc-style baseline (slow)")
    parser.add_argument("--skip-end-to-end", action="store_true")
    args = parser.parse_args()
    weights.fetch(log=lambda message: None)
    threads = configure_torch_threads()
    query, database, source = load_images()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"torch {torch.__version__}, {threads} thread(s), {os.cpu_count()} CPUs, "
          f"1-min load average {load:.2f}; images: {source}")
    bench = Bench(query, database, args.repeats)
    sizes = [int(s) for s in args.sizes.split(",")]
    bench_extraction_and_matching(bench, sizes)
    bench_disk_lightglue(bench, args.skip_hloc)
    if not args.skip_end_to_end:
        bench_end_to_end(bench, max(sizes))


if __name__ == "__main__":
    main()
