"""Local features and matching speed on this CPU: seconds per image, per pair, per query.

1. ``extraction``: seconds per image for sift, disk, aliked-n16 and xfeat with the image's
   long side at each ``--sizes`` (640 → 640×480, 1024 → 1024×768 for a 4:3 photo), and
   seconds per pair for sift+mnn, sift+adalam, disk+lightglue, disk+adalam,
   aliked-n16+lightglue and xfeat+lightglue (LighterGlue), on a real night ↔ day pair,
   since LightGlue's early stopping and pruning depend on what the images share.
2. ``disk-lightglue``: DISK + LightGlue at 1024 px with hloc's 5000 keypoints, the night
   photo against each of the 10 day photos (what a query's retrieved images are), side by
   side with an hloc-equivalent baseline: what hloc's ``match_features`` does for
   ``disk+lightglue`` — LightGlue with hloc's defaults (depth_confidence 0.95,
   width_confidence 0.99, filter_threshold 0.1, flash), one pair at a time, each pair's
   features read from features.h5 and its matches written to matches.h5, torch's default
   threads. The model is kornia's LightGlue (hloc calls cvg/LightGlue, whose CPU
   cross-attention builds the similarity matrix explicitly; kornia's fused attention is
   faster, so the baseline is, if anything, quicker than hloc). nocvl runs its own
   matching step (``match_pairs``, h5 in and out) as 1 process × every thread, alone and
   with ``db_3d_only``: only the day photos' keypoints
   that carry a 3-D point of a reference model reconstructed from the day photos with the
   same features and matcher (pycolmap, cached under ``--cache``). Each variant runs in a
   fresh process; setup (model load) is timed apart from the matching;
   ``--rounds`` interleave the variants, and each round's ratio is against the baseline
   run just before it.
3. ``--run RUN_DIR`` (a finished ``nocvl run --features disk --matcher lightglue``): the
   same comparison on that run's query pairs (``--max-pairs`` of them), with the run's
   re-triangulated reference model.
4. ``end-to-end``: one query extraction plus matching against every day photo (database
   features precomputed, as in a run), measured; and the same extrapolated to the
   pipeline's 50 retrieval pairs.

Images: ``../shared/data/sacre_coeur`` (night.jpg against the 10 day photos); without it,
textured stand-ins (and no reference model). Thread count: every core, or
``NOCVL_THREADS`` (see :func:`nocvl.features.learned.configure_torch_threads`).

    python benchmarks/bench_local_features.py [--sections extraction,disk-lightglue,end-to-end]
        [--sizes 640,1024] [--repeats 2] [--rounds 1] [--run RUN_DIR] [--skip-hloc]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import torch

from nocvl import weights
from nocvl.config import stable_hash
from nocvl.features import EXTRACTORS
from nocvl.features.base import LocalFeatures
from nocvl.features.learned import configure_torch_threads
from nocvl.images import read_image
from nocvl.io.h5 import read_matches
from nocvl.matching import MATCHERS
from nocvl.matching.base import keypoints_with_3d
from nocvl.steps.features import extract_features
from nocvl.steps.matches import match_pairs

SACRE_COEUR = Path(__file__).resolve().parents[2] / "shared" / "data" / "sacre_coeur"
COMBINATIONS = [
    ("sift", "mnn"),
    ("sift", "adalam"),
    ("disk", "lightglue"),
    ("disk", "adalam"),
    ("aliked-n16", "lightglue"),
    ("xfeat", "lightglue"),
]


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
    warps = [
        cv2.warpAffine(base, cv2.getRotationMatrix2D((1024, 768), 5 * k, 1 - 0.03 * k), (2048, 1536))
        for k in range(1, 6)
    ]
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
            database = [
                extractor.extract([as_input(d, extractor.grayscale)])[0] for d in self.database_images
            ]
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


def bench_extraction_and_matching(bench: Bench, sizes: list[int]) -> None:
    print(f"\n== extraction (s/image) and matching (s/pair), best of {bench.repeats}")
    print(
        f"{'features':<11} {'matcher':<10} {'size':>5} {'keypoints':>9} {'s/image':>8} {'s/pair':>8} {'matches':>8}"
    )
    for size in sizes:
        for features, matcher_name in COMBINATIONS:
            extracted = bench.features(features, size)
            seconds, matches = bench.pair(bench.matcher(matcher_name, extracted), extracted)
            print(
                f"{features:<11} {matcher_name:<10} {size:>5} {len(extracted.query):>9} "
                f"{extracted.seconds_per_image:>8.3f} {seconds:>8.3f} {matches:>8}"
            )


# -- DISK + LightGlue: nocvl against an hloc-equivalent baseline, side by side ------------


def cvg_cpu_cross_attention() -> None:
    """Make kornia's CrossBlock compute what cvg/LightGlue's (which hloc imports) computes
    off CUDA: one explicit similarity matrix and two softmaxes, where kornia calls the fused
    ``scaled_dot_product_attention`` twice (cvg's self-attention already uses it)."""
    from kornia.feature.lightglue import CrossBlock

    def forward(self, x0, x1, mask=None):
        qk0, qk1 = self.map_(self.to_qk, x0, x1)
        v0, v1 = self.map_(self.to_v, x0, x1)
        qk0, qk1, v0, v1 = (t.unflatten(-1, (self.heads, -1)).transpose(1, 2) for t in (qk0, qk1, v0, v1))
        scale = qk0.shape[-1] ** -0.25
        sim = torch.einsum("bhid, bhjd -> bhij", qk0 * scale, qk1 * scale)
        attn01 = torch.softmax(sim, dim=-1)
        attn10 = torch.softmax(sim.transpose(-2, -1).contiguous(), dim=-1)
        m0 = torch.einsum("bhij, bhjd -> bhid", attn01, v1)
        m1 = torch.einsum("bhji, bhjd -> bhid", attn10.transpose(-2, -1), v0)
        m0, m1 = self.map_(lambda t: t.transpose(1, 2).flatten(start_dim=-2), m0, m1)
        m0, m1 = self.map_(self.to_out, m0, m1)
        return x0 + self.ffn(torch.cat([x0, m0], -1)), x1 + self.ffn(torch.cat([x1, m1], -1))

    CrossBlock.forward = forward


def hloc_match(
    features: str, pairs: list[tuple[str, str]], output: str, cvg: bool = False
) -> dict[str, float]:
    """hloc's match_features for disk+lightglue on this CPU, in a fresh process: LightGlue
    with hloc's defaults, pairs one at a time (batch 1), each pair's features read from the
    h5 file and its matches appended to matches.h5, torch's default thread count. ``cvg``:
    with cvg/LightGlue's CPU cross-attention, as hloc itself runs it."""
    from nocvl.matching.lightglue import LightGlueConfig, build_lightglue

    if cvg:
        cvg_cpu_cross_attention()
    start = time.perf_counter()
    # kornia's LightGlue('disk', ...) with the same weights file, which it would download.
    model = build_lightglue(
        "disk", LightGlueConfig(depth_confidence=0.95, width_confidence=0.99, filter_threshold=0.1)
    )
    assert model.conf.flash and not model.conf.mp
    setup = time.perf_counter() - start
    start = time.perf_counter()
    for name0, name1 in pairs:
        data = {}
        with h5py.File(features, "r") as handle:  # as hloc's FeaturePairsDataset, per pair
            for suffix, name in (("0", name0), ("1", name1)):
                for key in ("keypoints", "descriptors", "image_size"):
                    data[key + suffix] = torch.from_numpy(handle[name][key].__array__()).float()[None]
        with torch.no_grad():
            prediction = model(
                {
                    f"image{i}": {
                        "keypoints": data[f"keypoints{i}"],
                        "descriptors": data[f"descriptors{i}"].transpose(-1, -2),
                        "image_size": data[f"image_size{i}"],
                    }
                    for i in (0, 1)
                }
            )
        with h5py.File(output, "a") as handle:
            group = handle.require_group("/".join(n.replace("/", "-") for n in (name0, name1)))
            group.create_dataset("matches0", data=prediction["matches0"][0].short().numpy())
            group.create_dataset("matching_scores0", data=prediction["matching_scores0"][0].half().numpy())
    return {"setup": setup, "seconds": time.perf_counter() - start, "threads": torch.get_num_threads()}


def nocvl_match(
    features: str,
    pairs: list[tuple[str, str]],
    output: str,
    options: dict[str, Any],
    subsets: dict[str, np.ndarray] | None,
) -> dict[str, float]:
    """nocvl's matching step (match_pairs: h5 in, h5 out) in a fresh process."""
    start = time.perf_counter()
    matcher = MATCHERS.load("lightglue")(**options)
    matcher.check_features({"name": "disk"})
    matcher.model()
    threads = f"1x{torch.get_num_threads()}"
    setup = time.perf_counter() - start
    start = time.perf_counter()
    match_pairs(matcher, Path(features), pairs, Path(output), subsets=subsets)
    seconds = time.perf_counter() - start
    return {"setup": setup, "seconds": seconds, "threads": threads}


def in_fresh_process(function: Callable[..., dict[str, float]], *args: Any) -> dict[str, float]:
    """Each variant in its own new process: torch's thread pools and caches start clean."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(function, *args).result()


@dataclass
class Variant:
    label: str
    options: dict[str, Any] | None  # None: the hloc-equivalent baseline
    subsets: bool = False
    runs: list[dict[str, float]] = field(default_factory=list)
    matches: int = 0
    correspondences: int = 0


def count_matches(
    path: Path, pairs: list[tuple[str, str]], with_3d: dict[str, np.ndarray] | None
) -> tuple[int, int]:
    """(matches, matches whose database keypoint carries a 3-D point) over the pairs."""
    total = correspondences = 0
    with h5py.File(path, "r") as handle:
        for query, db in pairs:
            found, _ = read_matches(handle, query, db)
            total += len(found)
            if with_3d is not None:
                correspondences += int(np.isin(found[:, 1], with_3d[db]).sum())
    return total, correspondences


def compare_matching(
    title: str,
    features: Path,
    pairs: list[tuple[str, str]],
    with_3d: dict[str, np.ndarray] | None,
    rounds: int,
    skip_hloc: bool,
    cvg: bool = False,
) -> None:
    variants = [] if skip_hloc else [Variant("hloc-equivalent", None)]
    if cvg:
        variants.append(Variant("hloc, cvg CPU cross-attention", {"cvg": True}))
    variants.append(Variant("nocvl 1 process", {}))
    if with_3d is not None:
        variants.append(Variant("nocvl 1 process + db_3d_only", {"db_3d_only": True}, subsets=True))
    kept = ""
    if with_3d is not None:
        dbs = sorted({db for _, db in pairs})
        with h5py.File(features, "r") as handle:
            sizes = [handle[db]["keypoints"].shape[0] for db in dbs]
        kept = (
            f"; database keypoints with a 3-D point: {sum(len(with_3d[d]) for d in dbs) / len(dbs):.0f} "
            f"of {sum(sizes) / len(dbs):.0f} per image"
        )
    print(f"\n== {title}: {len(pairs)} pairs, {rounds} round(s), each variant in a fresh process{kept}")
    with tempfile.TemporaryDirectory(prefix="bench-lightglue-") as scratch:
        for round_index in range(rounds):
            for k, variant in enumerate(variants):
                output = Path(scratch) / f"matches-{round_index}-{k}.h5"
                if variant.options is None:
                    result = in_fresh_process(hloc_match, str(features), pairs, str(output))
                elif "cvg" in variant.options:
                    result = in_fresh_process(hloc_match, str(features), pairs, str(output), True)
                else:
                    result = in_fresh_process(
                        nocvl_match,
                        str(features),
                        pairs,
                        str(output),
                        variant.options,
                        with_3d if variant.subsets else None,
                    )
                variant.runs.append(result)
                variant.matches, variant.correspondences = count_matches(output, pairs, with_3d)
                load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
                print(
                    f"   round {round_index + 1} {variant.label:<36} {result['seconds'] / len(pairs):7.2f} s/pair "
                    f"(setup {result['setup']:.1f} s, threads {result['threads']}, load {load:.1f})",
                    flush=True,
                )
    # Ratios per round (each against the baseline timed in the same round), then the median.
    references = [v for v in variants if v.options is None or "cvg" in v.options]
    header = (
        f"{'variant':<38} {'s/pair':>7}"
        + "".join(f" {'vs ' + ('hloc-eq' if r.options is None else 'cvg'):>8}" for r in references)
        + f" {'matches':>8}"
    )
    if with_3d is not None:
        header += f" {'2D-3D':>7}"
    print(header)
    for variant in variants:
        per_pair = statistics.median(r["seconds"] for r in variant.runs) / len(pairs)
        line = f"{variant.label:<38} {per_pair:>7.2f}"
        for reference in references:
            ratio = statistics.median(
                b["seconds"] / v["seconds"] for b, v in zip(reference.runs, variant.runs)
            )
            line += f" {ratio:>7.2f}x"
        line += f" {variant.matches:>8}"
        if with_3d is not None:
            line += f" {variant.correspondences:>7}"
        print(line)
    if with_3d is not None:
        print(
            "2D-3D: matches on database keypoints with a 3-D point, the correspondences PnP gets "
            "(db_3d_only matches nothing else)"
        )


def sacre_coeur_disk_lightglue(cache: Path, rounds: int, skip_hloc: bool, cvg: bool) -> None:
    """The night photo against the 10 day photos at 1024 px, 5000 keypoints, with the day
    photos' reference model (built once, cached)."""
    from nocvl.sfm.reconstruct import reconstruct

    if not SACRE_COEUR.exists():
        print(f"\n== DISK + LightGlue at 1024 px: skipped, {SACRE_COEUR} is absent")
        return
    extractor = EXTRACTORS.load("disk")(resize_max=1024, max_keypoints=5000)
    key = stable_hash([extractor.identity(), MATCHERS.load("lightglue")(features="disk").identity()])
    folder = cache / f"sacre_coeur-disk-lightglue-{key}"
    folder.mkdir(parents=True, exist_ok=True)
    day = sorted(p.relative_to(SACRE_COEUR).as_posix() for p in (SACRE_COEUR / "mapping").glob("*.jpg"))
    features = folder / "features.h5"
    extract_features(extractor, SACRE_COEUR, ["query/night.jpg", *day], features)
    model_dir = folder / "reference"
    with_3d = None
    try:
        import pycolmap

        if not (model_dir / "points3D.bin").exists():
            print(f"building the day photos' reference model once (DISK + LightGlue, pycolmap) → {model_dir}")
            matcher = MATCHERS.load("lightglue")()
            matcher.check_features(extractor.identity())
            reconstruct(SACRE_COEUR, day, extractor, matcher, features, folder / "db-matches.h5", model_dir)
        model = pycolmap.Reconstruction(str(model_dir))
        with_3d = {name: keep for name, keep in keypoints_with_3d(model).items()}
        missing = [name for name in day if name not in with_3d]
        print(
            f"reference model: {model.num_reg_images()} of {len(day)} day photos registered, "
            f"{model.num_points3D()} points" + (f"; not registered: {', '.join(missing)}" if missing else "")
        )
        for name in missing:  # no pose, so no 3-D point: nothing of it can become a correspondence
            with_3d[name] = np.zeros(0, np.int64)
    except Exception as error:  # noqa: BLE001 - the speed figures stand without the model
        print(f"no reference model ({type(error).__name__}: {error}); db_3d_only skipped")
    pairs = [("query/night.jpg", name) for name in day]
    compare_matching(
        "DISK + LightGlue at 1024 px, max 5000 keypoints, night photo ↔ 10 day photos",
        features,
        pairs,
        with_3d,
        rounds,
        skip_hloc,
        cvg,
    )


def run_disk_lightglue(run_dir: Path, max_pairs: int, rounds: int, skip_hloc: bool, cvg: bool) -> None:
    """The same comparison on a finished run's query pairs and re-triangulated reference model."""
    import pycolmap

    manifest = json.loads((run_dir / "manifest.json").read_text())
    config = json.loads((run_dir / "config.json").read_text())["config"]
    if (config["features"]["name"], config["matcher"]["name"]) != ("disk", "lightglue"):
        raise SystemExit(
            f"{run_dir} is a {config['features']['name']}+{config['matcher']['name']} run, not disk+lightglue"
        )
    ranked: dict[str, list[str]] = {}
    for line in Path(manifest["pairs"]).read_text().splitlines():
        if line.strip():
            query, db = line.split()
            ranked.setdefault(query, []).append(db)
    deepest = max(config["top_n"])
    pairs = [(q, db) for q, dbs in ranked.items() for db in dbs[:deepest]]
    pairs = pairs[:: max(1, len(pairs) // max_pairs)][:max_pairs]  # spread over the queries
    with_3d = keypoints_with_3d(pycolmap.Reconstruction(manifest["reference_model"]))
    with h5py.File(manifest["features"], "r") as handle:
        size = handle[pairs[0][0]]["image_size"][()]
    compare_matching(
        f"DISK + LightGlue on {run_dir} ({size[0]}x{size[1]} px queries, "
        f"{config['features']['options'] or 'default'} features)",
        Path(manifest["features"]),
        pairs,
        with_3d,
        rounds,
        skip_hloc,
        cvg,
    )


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
        print(
            f"  {features}+{matcher_name}: {seconds:.2f} s/query measured; "
            f"~{extrapolated:.1f} s/query extrapolated to 50 pairs"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", default="extraction,disk-lightglue,end-to-end")
    parser.add_argument("--sizes", default="640,1024")
    parser.add_argument("--repeats", type=int, default=2, help="extraction section: best of this many")
    parser.add_argument("--rounds", type=int, default=1, help="disk-lightglue: interleaved rounds (median)")
    parser.add_argument("--run", type=Path, help="also compare on this finished disk+lightglue run's pairs")
    parser.add_argument("--max-pairs", type=int, default=20, help="pairs of --run to time")
    parser.add_argument("--cache", type=Path, default=Path("outputs/cache/bench-local-features"))
    parser.add_argument("--skip-hloc", action="store_true", help="skip the hloc-equivalent baseline (slow)")
    parser.add_argument(
        "--cvg",
        action="store_true",
        help="also time the baseline with cvg/LightGlue's CPU cross-attention (what hloc runs)",
    )
    args = parser.parse_args()
    sections = set(args.sections.split(",")) - {""}
    unknown = sections - {"extraction", "disk-lightglue", "end-to-end"}
    if unknown:
        parser.error(f"unknown sections {', '.join(sorted(unknown))}")
    weights.fetch(log=lambda message: None)
    threads = configure_torch_threads()
    query, database, source = load_images()
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(
        f"torch {torch.__version__}, {threads} thread(s), {os.cpu_count()} CPUs, "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; images: {source}"
    )
    bench = Bench(query, database, args.repeats)
    sizes = [int(s) for s in args.sizes.split(",")]
    if "extraction" in sections:
        bench_extraction_and_matching(bench, sizes)
    if "disk-lightglue" in sections:
        sacre_coeur_disk_lightglue(args.cache, args.rounds, args.skip_hloc, args.cvg)
    if args.run is not None:
        run_disk_lightglue(args.run, args.max_pairs, args.rounds, args.skip_hloc, args.cvg)
    if "end-to-end" in sections:
        bench_end_to_end(bench, max(sizes))


if __name__ == "__main__":
    main()
