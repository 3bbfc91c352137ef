"""SuperPoint, SuperPoint + LightGlue and SuperPoint + SuperGlue against hloc and the authors' code.

Random weights in the released layouts (``random_state_dict`` of nocvl's SuperPoint, SuperGlue
and LightGlue modules: seeded, then made informative — zero-sum SuperPoint filters and a ×1e5
detector head, SuperGlue / LightGlue projections of 20·I + 0.2 × random — so that there are
hundreds of keypoints and some matches) are written once; hloc's ``extract_features`` and
``match_features`` run on them in the reference venv (``superpoint_reference.py``: hloc's
SuperPoint wraps SuperGluePretrainedNetwork's, hloc's LightGlue is cvg/LightGlue's), nocvl runs
here on the same images (the shared Sacré-Cœur photos, found in a ``shared/data/sacre_coeur``
above this file or at ``$NOCVL_SHARED_DATA``; else generated ones) and the same pairs.

Rows: keypoints (same count, ≤ 0.01 px), descriptors (max |Δ| ≤ 1e-5), scores, keypoints
paired in raster order; matches0 identical for both matchers on hloc's features (the matcher
alone), and the matches as keypoint pairs identical on each side's own features (end to end);
matching scores within hloc's fp16 storage.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch

from nocvl.features.base import LocalFeatures, read_features
from nocvl.features.superpoint import SuperPointExtractor
from nocvl.features.superpoint import random_state_dict as superpoint_weights
from nocvl.images import read_image
from nocvl.io.h5 import pair_key
from nocvl.matching.lightglue import LightGlueMatcher
from nocvl.matching.lightglue import random_state_dict as lightglue_weights
from nocvl.matching.superglue import SuperGlueMatcher
from nocvl.matching.superglue import random_state_dict as superglue_weights

from . import Row, run_reference, snapshot_commit

HERE = Path(__file__).resolve().parent
# hloc's superpoint_aachen recipe (nms_radius 3, 4096 keypoints at 1024 px) scaled down for a
# 2-core CPU, and hloc's extractor defaults with its corrected sampling, extraction only.
VARIANTS = [
    {
        "name": "aachen-480",
        "model": {"nms_radius": 3, "max_keypoints": 512},
        "preprocessing": {"resize_max": 480},
        "match": True,
        "label": "superpoint_aachen, resize_max=480 max_keypoints=512",
    },
    {
        "name": "defaults-fixed-320",
        "model": {"nms_radius": 4, "max_keypoints": -1, "fix_sampling": True},
        "preprocessing": {"resize_max": 320},
        "match": False,
        "label": "hloc defaults (nms 4, all keypoints) + fix_sampling, resize_max=320",
    },
]


def image_folder(work: Path) -> tuple[Path, list[str]]:
    """The shared Sacré-Cœur photos (10 day + 1 night), else six generated images."""
    candidates = [Path(os.environ["NOCVL_SHARED_DATA"])] if "NOCVL_SHARED_DATA" in os.environ else []
    candidates += [parent / "shared" / "data" for parent in HERE.parents]
    for data in candidates:
        folder = data / "sacre_coeur"
        if (folder / "mapping").is_dir():
            names = sorted(p.relative_to(folder).as_posix() for p in folder.glob("*/*.jpg"))
            return folder, names
    folder = work / "images"
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    scene = cv2.GaussianBlur(
        cv2.resize(rng.integers(0, 256, (120, 160), dtype=np.uint8), (960, 720)), (5, 5), 0
    )
    names = []
    for k in range(6):
        names.append(f"synthetic-{k}.png")
        cv2.imwrite(str(folder / names[-1]), scene[20 * k : 20 * k + 600, 30 * k : 30 * k + 800])
    return folder, names


def pairs_of(names: list[str]) -> list[tuple[str, str]]:
    """Consecutive images, and the last (the night photo) with the first three."""
    return [(a, b) for a, b in zip(names[:-1], names[1:])] + [(names[-1], n) for n in names[:3]]


def raster_order(features: LocalFeatures) -> np.ndarray:
    """Keypoint indices sorted by (y, x): NMS leaves one keypoint per position, so two
    extractions can be compared whatever order near-equal scores put them in."""
    return np.lexsort((features.keypoints[:, 0], features.keypoints[:, 1]))


def compare_features(
    ours: dict[str, LocalFeatures], theirs: h5py.File
) -> tuple[int, int, float, float, float]:
    """(images with the same count, total keypoints, max keypoint |Δ| px, max descriptor |Δ|,
    max score |Δ|), keypoints paired in raster order."""
    same, total, dk, dd, ds = 0, 0, 0.0, 0.0, 0.0
    for name, mine in ours.items():
        ref = read_features(theirs, name)
        total += len(ref)
        if len(ref) != len(mine):
            continue
        same += 1
        a, b = raster_order(mine), raster_order(ref)
        dk = max(dk, float(np.abs(ref.keypoints[b] - mine.keypoints[a]).max(initial=0)))
        dd = max(dd, float(np.abs(ref.descriptors[b] - mine.descriptors[a]).max(initial=0)))
        ds = max(ds, float(np.abs(ref.scores[b] - mine.scores[a]).max(initial=0)))
    return same, total, dk, dd, ds


def matched_points(matches0: np.ndarray, f0: LocalFeatures, f1: LocalFeatures) -> set[tuple[float, ...]]:
    """The matches as keypoint coordinates (x0, y0, x1, y1), rounded to 0.01 px: comparable
    across two extractions that list the same keypoints in another order."""
    valid = np.flatnonzero(matches0 > -1)
    rows = np.round(np.hstack([f0.keypoints[valid], f1.keypoints[matches0[valid]]]), 2)
    return {tuple(row) for row in rows.tolist()}


def check(reference_src: Path, reference_python: Path, work: Path) -> list[Row]:
    work.mkdir(parents=True, exist_ok=True)
    weights = {
        "superpoint": work / "superpoint_v1.pth",
        "superglue": work / "superglue_outdoor.pth",
        "lightglue": work / "superpoint_lightglue.pth",
    }
    torch.save(superpoint_weights(seed=0), weights["superpoint"])
    torch.save(superglue_weights(seed=0), weights["superglue"])
    torch.save(lightglue_weights("superpoint", seed=0), weights["lightglue"])
    images, names = image_folder(work)
    pairs = pairs_of(names)
    (work / "pairs.txt").write_text("".join(f"{a} {b}\n" for a, b in pairs))
    spec = {
        "images": str(images),
        "names": names,
        "pairs": str(work / "pairs.txt"),
        "weights": {k: str(v) for k, v in weights.items()},
        "variants": VARIANTS,
    }
    (work / "spec.json").write_text(json.dumps(spec))
    run_reference(reference_python, HERE / "superpoint_reference.py", reference_src, work, work / "spec.json")

    hloc = f"cvg/Hierarchical-Localization@{snapshot_commit(reference_src / 'cvg+Hierarchical-Localization')}"
    magicleap = snapshot_commit(reference_src / "magicleap+SuperGluePretrainedNetwork")
    lightglue = snapshot_commit(reference_src / "cvg+LightGlue")
    torch.set_num_threads(1)
    rows: list[Row] = []
    for variant in VARIANTS:
        options = {**variant["model"], **variant["preprocessing"]}
        extractor = SuperPointExtractor(weights=str(weights["superpoint"]), device="cpu", **options)
        ours = {name: extractor.extract([read_image(images / name, grayscale=True)])[0] for name in names}
        reference = f"{hloc} extractors/superpoint.py + magicleap/SuperGluePretrainedNetwork@{magicleap}"
        label = variant["label"]
        with h5py.File(work / f"hloc-features-{variant['name']}.h5", "r") as handle:
            same, total, dk, dd, ds = compare_features(ours, handle)
            theirs = {name: read_features(handle, name) for name in names}
        rows += [
            Row("superpoint", label, f"images with the same keypoint count ({total} keypoints)",
                f"{same}/{len(names)}", "all", same == len(names), reference),
            Row("superpoint", label, "keypoints max |Δ| (px, original image)", dk, "≤ 0.01", dk <= 0.01, reference),
            Row("superpoint", label, "descriptors max |Δ|", dd, "≤ 1e-5", dd <= 1e-5, reference),
            Row("superpoint", label, "scores max |Δ|", ds, "≤ 1e-5", ds <= 1e-5, reference),
        ]  # fmt: skip
        if not variant["match"]:
            continue
        matchers = {
            "superpoint+lightglue": (
                LightGlueMatcher(device="cpu", weights=str(weights["lightglue"])),
                f"{hloc} matchers/lightglue.py + cvg/LightGlue@{lightglue}",
            ),
            "superglue": (
                SuperGlueMatcher(device="cpu", weights=str(weights["superglue"])),
                f"{hloc} matchers/superglue.py + magicleap/SuperGluePretrainedNetwork@{magicleap}",
            ),
        }
        for recipe, (matcher, reference) in matchers.items():
            matcher.check_features(extractor.identity())
            on_theirs = matcher.match([(theirs[a], theirs[b]) for a, b in pairs])
            on_ours = matcher.match([(ours[a], ours[b]) for a, b in pairs])
            with h5py.File(work / f"hloc-matches-{recipe}-{variant['name']}.h5", "r") as handle:
                stored = [
                    (handle[pair_key(a, b)]["matches0"][()], handle[pair_key(a, b)]["matching_scores0"][()])
                    for a, b in pairs
                ]
            count = sum(int((m > -1).sum()) for m, _ in stored)
            same_input = sum(np.array_equal(m, s[0]) for (m, _), s in zip(on_theirs, stored))
            end_to_end = sum(
                matched_points(m, ours[a], ours[b]) == matched_points(s[0], theirs[a], theirs[b])
                for (m, _), s, (a, b) in zip(on_ours, stored, pairs)
            )
            score = max(
                float(np.abs(sc - s[1].astype(np.float32)).max(initial=0))
                for (_, sc), s in zip(on_theirs, stored)
            )
            method = "superpoint+lightglue" if recipe != "superglue" else "superpoint+superglue"
            name = f"hloc '{recipe}' recipe on {label}"
            rows += [
                Row(method, name, f"pairs with identical matches0, hloc's features ({count} matches in {len(pairs)} pairs)",
                    f"{same_input}/{len(pairs)}", "all", same_input == len(pairs), reference),
                Row(method, name, "pairs with identical matches (as keypoint pairs), each side's own features",
                    f"{end_to_end}/{len(pairs)}", "all", end_to_end == len(pairs), reference),
                Row(method, name, "matching_scores0 max |Δ| (hloc stores fp16)", score, "≤ 1e-3", score <= 1e-3, reference),
            ]  # fmt: skip
    return rows


if __name__ == "__main__":  # for a direct run: python -m reference_checks.superpoint REF REFPYTHON WORK
    for row in check(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])):
        print(row.markdown())
