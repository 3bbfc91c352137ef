"""``nocvl run --dataset colmap:<folder>`` on an images-only scene, through the CLI.

The real scene is ``../shared/data/sacre_coeur`` (10 day photos in ``mapping/``, a night
photo in ``query/``): the reference model is built with the run's SIFT features, then
the night photo is localized against it. Skipped when the shared data is absent.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from nocvl.cli import main
from nocvl.config import ReconstructionConfig
from nocvl.io.text import read_poses
from nocvl.steps.reference import similar_image_pairs
from nocvl.workspace import Workspace

RUN = "vlad+sift+mnn"


class MeanColourRetriever:
    """A plug-in stand-in for VLAD: the mean RGB colour, L2-normalised."""

    dim = 3

    def prepare(self, image_root: Path, database: list[str], workdir: Path) -> None:
        """Nothing to learn."""

    def identity(self) -> dict[str, str]:
        return {"name": "mean-colour"}

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        means = np.stack([image.reshape(-1, 3).mean(axis=0) for image in images]).astype(np.float32) + 1.0
        return means / np.linalg.norm(means, axis=1, keepdims=True)


def test_retrieval_reconstruction_pairs_are_unordered_and_unique(tmp_path: Path) -> None:
    """Mutual neighbours come back in both directions; COLMAP's database takes one match
    list per image pair (a repeat was an SQLite constraint error)."""
    names = [f"mapping/{i}.png" for i in range(6)]
    for i, name in enumerate(names):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(tmp_path / name), np.full((8, 8, 3), (40 * i, 255 - 40 * i, 128), np.uint8))
    config = ReconstructionConfig(pairs="retrieval", num_pairs=2, retrieval=f"{__name__}:MeanColourRetriever")
    pairs = similar_image_pairs(tmp_path, names, Workspace(tmp_path / "cache"), config)
    assert pairs and all(a != b for a, b in pairs)
    assert len({frozenset(pair) for pair in pairs}) == len(pairs)
    assert {name for pair in pairs for name in pair} == set(names)


def run_cli(args: list[str]) -> tuple[str, str]:
    """(stdout, stderr) of ``nocvl`` with ``args``, which must succeed."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    assert code == 0, err.getvalue()[-2000:]
    return out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def sacre_coeur_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, str]]]:
    """Two identical runs on the shared scene: (output root, [(stdout, stderr)] × 2)."""
    scene = Path(__file__).resolve().parents[2] / "shared" / "data" / "sacre_coeur"
    if not (scene / "mapping").is_dir():
        pytest.skip(f"reference data not found at {scene}")
    out = tmp_path_factory.mktemp("colmap_cli")
    # The night photo is 2816 px wide, the day photos about 1000: SIFT on the same scale.
    args = [
        "run",
        "--dataset",
        f"colmap:{scene}",
        "--retrieval",
        "vlad",
        "--features",
        "sift",
        "--feature-opt",
        "resize_max=1024",
        "--matcher",
        "mnn",
        "--num-pairs",
        "10",
        "--top-n",
        "1,10",
        "--out",
        str(out / "outputs"),
        "--pairs-dir",
        str(out / "pairs"),
    ]
    return out / "outputs", [run_cli(args), run_cli(args)]


@pytest.mark.slow
def test_images_only_scene_is_reconstructed_and_the_night_photo_localized(sacre_coeur_runs) -> None:
    outputs, ((table, log), _) = sacre_coeur_runs
    folder = outputs / "sacre_coeur" / RUN
    assert "reconstruction: 10 of 10 images registered" in log
    assert "reconstructed model: computed 1 of 1" in log.splitlines()  # a step like the others
    assert "no ground truth for sacre_coeur" in table and "results_top1.txt, results_top10.txt" in table
    assert "queries" not in table  # no table header without rows
    manifest = json.loads((folder / "manifest.json").read_text())
    model = pycolmap.Reconstruction(manifest["reference_model"])
    assert model.num_reg_images() >= 8 and model.num_points3D() >= 200
    (retrieval,) = [
        json.loads(line) for line in (folder / "logs" / "retrieval.jsonl").read_text().splitlines()
    ]
    assert retrieval["query"] == "query/night.jpg" and len(retrieval["retrieved"]) == 10
    (top10,) = [json.loads(line) for line in (folder / "logs" / "top10.jsonl").read_text().splitlines()]
    assert top10["localized"] and top10["num_inliers"] >= 30
    poses = read_poses(folder / "results_top10.txt")
    assert list(poses) == ["query/night.jpg"]  # a scene without a benchmark server: full names
    center = poses["query/night.jpg"].center
    centers = np.array([image.projection_center() for image in model.images.values()])
    spread = np.linalg.norm(centers - centers.mean(axis=0), axis=1).max()
    assert np.linalg.norm(center - centers.mean(axis=0)) < 3 * spread  # among the day cameras


@pytest.mark.slow
def test_a_second_run_on_the_scene_recomputes_nothing(sacre_coeur_runs) -> None:
    outputs, ((first_table, _), (second_table, second_log)) = sacre_coeur_runs
    lines = second_log.splitlines()
    assert not [line for line in lines if line.startswith("reconstruction:") or ": computed" in line]
    for step in (
        "reconstructed model",
        "global descriptors",
        "local features",
        "reference model",
        "query matches",
        "localization",
    ):
        assert f"{step}: cached" in lines, second_log[-2000:]
    assert second_table == first_table
