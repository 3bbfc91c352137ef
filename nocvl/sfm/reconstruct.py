"""A reference model from images only: the COLMAP side (the steps that extract and match
are in :mod:`nocvl.steps.reference`).

As hloc's reconstruction does: with the chosen features matched over exhaustive (or
retrieval) pairs, write a COLMAP database — cameras from EXIF, else focal = 1.2 × max
side (COLMAP's guess), SIMPLE_RADIAL — verify the matches geometrically, and run
pycolmap's incremental mapping, seeded and single-threaded so that a rebuild is identical.
pycolmap 4.x needs rigs and frames in the database (``import_images`` writes them); older
call patterns silently produce empty models, so the result is checked for registered
images and 3-D points.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import combinations
from pathlib import Path

from ..config import ReconstructionConfig
from ..errors import ConfigError, NocvlError
from ..io.colmap import quiet_colmap
from ..io.h5 import open_for_reading, read_matches


def exhaustive_pairs(names: Sequence[str]) -> list[tuple[str, str]]:
    return list(combinations(sorted(names), 2))


def write_database(
    database_path: Path,
    image_root: Path,
    names: Sequence[str],
    features_path: Path,
    matches_path: Path,
    pairs: Sequence[tuple[str, str]],
    camera_mode: str,
) -> None:
    import numpy as np
    import pycolmap

    pycolmap.Database.open(str(database_path)).close()
    try:
        mode = pycolmap.CameraMode.__members__[camera_mode]
    except KeyError:
        raise ConfigError(
            f"unknown camera_mode '{camera_mode}'; valid: {', '.join(pycolmap.CameraMode.__members__)}"
        ) from None
    with quiet_colmap():
        pycolmap.import_images(str(database_path), str(image_root), mode, list(names))
    with (
        pycolmap.Database.open(str(database_path)) as database,
        open_for_reading(features_path, "local features") as features,
        open_for_reading(matches_path, "matching") as matches,
    ):
        image_id = {image.name: image.image_id for image in database.read_all_images()}
        for name in names:
            # hloc keypoints have the top-left pixel centre at 0; COLMAP at 0.5.
            keypoints = features[name]["keypoints"][()].astype(np.float32) + 0.5
            database.write_keypoints(image_id[name], keypoints)
        for name0, name1 in pairs:
            indices, _ = read_matches(matches, name0, name1)
            database.write_matches(image_id[name0], image_id[name1], indices.astype(np.uint32))


def incremental_mapping(database_path: Path, image_root: Path, scratch: Path, config: ReconstructionConfig):
    """The largest model pycolmap builds, checked to be a real reconstruction."""
    import pycolmap

    options = pycolmap.IncrementalPipelineOptions()
    # Every RANSAC and sampling seed, and one thread: otherwise two runs differ.
    options.random_seed = options.mapper.random_seed = options.triangulation.random_seed = config.seed
    options.num_threads = options.mapper.num_threads = 1
    options.min_model_size = config.min_model_size
    scratch.mkdir(parents=True, exist_ok=True)
    with quiet_colmap():
        models = pycolmap.incremental_mapping(str(database_path), str(image_root), str(scratch), options)
    if not models:
        raise NocvlError(
            f"incremental mapping of the images under {image_root} registered no model. Fix: "
            "give more overlapping images, or denser features (e.g. --feature-opt max_keypoints=8192)"
        )
    best = max(models.values(), key=lambda model: model.num_reg_images())
    if best.num_reg_images() < config.min_model_size or best.num_points3D() == 0:
        raise NocvlError(
            f"incremental mapping registered {best.num_reg_images()} images and "
            f"{best.num_points3D()} points. Fix: give more overlapping images"
        )
    return best


def verify_pairs(database: Path, pairs_file: Path, seed: int) -> None:
    """COLMAP's two-view geometric verification of the matches in ``database``, seeded."""
    import pycolmap

    with quiet_colmap():
        verification = pycolmap.TwoViewGeometryOptions()
        verification.ransac.random_seed = seed
        pycolmap.verify_matches(str(database), str(pairs_file), verification)
