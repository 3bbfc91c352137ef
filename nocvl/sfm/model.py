"""Small helpers over pycolmap 4.x reconstructions (rigs and frames included).

A model nocvl writes carries ``nocvl-checksums.json`` (size and sha256 of each file), and a
cached model is checked against it before pycolmap reads it: pycolmap does not detect a
damaged model reliably (a truncated ``points3D.bin`` makes it loop forever or fail an
internal check, a truncated ``cameras.bin`` loads with made-up parameters).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pycolmap

from ..io.atomic import set_aside
from ..io.colmap import CHECKSUMS, checksums

logger = logging.getLogger(__name__)


def poses_only_copy(reference: pycolmap.Reconstruction) -> pycolmap.Reconstruction:
    """Cameras and posed images of ``reference`` with no keypoints and no 3-D points."""
    empty = pycolmap.Reconstruction()
    for camera in reference.cameras.values():
        empty.add_camera_with_trivial_rig(camera)
    for image_id in sorted(reference.reg_image_ids()):
        image = reference.image(image_id)
        empty.add_image_with_trivial_frame(
            pycolmap.Image(name=image.name, camera_id=image.camera_id, image_id=image.image_id),
            image.cam_from_world(),
        )
    return empty


def model_problem(folder: Path) -> str | None:
    """Why the model folder that nocvl wrote at ``folder`` cannot be trusted, or None."""
    try:
        recorded = json.loads((folder / CHECKSUMS).read_text())
    except FileNotFoundError:
        return f"no {CHECKSUMS} (written by an older nocvl, or not by nocvl)"
    except (ValueError, UnicodeDecodeError):
        return f"{CHECKSUMS} is damaged"
    actual = checksums(folder)
    for name, expected in recorded.items():
        if name not in actual:
            return f"{name} is missing"
        if actual[name]["size"] != expected["size"]:
            return f"{name} has {actual[name]['size']} bytes, {expected['size']} were written"
        if actual[name] != expected:
            return f"{name} changed since it was written (sha256)"
    return None


def _set_aside_model(folder: Path, problem: str) -> None:
    moved = set_aside(folder)
    logger.warning(
        f"the cached model {folder} is unusable ({problem}); moved it to {moved.name} and building it again"
    )


def cached_model_usable(folder: Path) -> bool:
    """Whether the model nocvl cached at ``folder`` is there and matches its checksums (the files
    are hashed, not parsed). A folder that fails them is set aside (``<name>.corrupt-<UTC
    time>``) with one warning, so the caller builds the model again."""
    folder = Path(folder)
    if not folder.exists():
        return False
    problem = model_problem(folder)
    if problem is not None:
        _set_aside_model(folder, problem)
    return problem is None


def images_by_name(reconstruction: pycolmap.Reconstruction) -> dict[str, pycolmap.Image]:
    return {image.name: image for image in reconstruction.images.values()}


def projection_matrix(image: pycolmap.Image, camera: pycolmap.Camera) -> np.ndarray:
    return camera.calibration_matrix() @ np.asarray(image.cam_from_world().matrix())
