"""Finding, reading and writing COLMAP model folders (binary or text)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..errors import MissingFileError
from .atomic import atomic_dir, write_json
from .paths import check_names_inside

MODEL_FILES = ("cameras", "images", "points3D")
CHECKSUMS = "nocvl-checksums.json"  # written next to every model nocvl writes


def find_model_dir(path: Path) -> Path:
    """``path`` if it holds a COLMAP model (binary or text), else a clear error."""
    for extension in (".bin", ".txt"):
        if all((path / f"{stem}{extension}").exists() for stem in MODEL_FILES):
            return path
    raise MissingFileError(
        path / "cameras.bin", "put the COLMAP model (cameras, images, points3D as .bin or .txt) there"
    )


def model_image_names(model_dir: Path, image_root: Path | None = None) -> list[str]:
    """The model's image names, each checked to stay inside ``image_root`` when given."""
    import pycolmap

    model_dir = find_model_dir(model_dir)
    reconstruction = pycolmap.Reconstruction(str(model_dir))
    names = sorted(image.name for image in reconstruction.images.values())
    if image_root is not None:
        images_file = next(p for p in (model_dir / "images.bin", model_dir / "images.txt") if p.exists())
        check_names_inside(image_root, names, images_file)
    return names


def checksums(folder: Path) -> dict[str, dict[str, int | str]]:
    """Size and sha256 of every file of a model folder (what :func:`write_model` records)."""
    files = sorted(path for path in folder.iterdir() if path.is_file() and path.name != CHECKSUMS)
    return {
        path.name: {"size": path.stat().st_size, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
        for path in files
    }


def write_model(reconstruction: Any, destination: Path) -> None:
    """Write a binary model folder atomically (a temporary folder renamed into place), with
    the checksums that :func:`nocvl.sfm.model.cached_model_usable` verifies."""
    destination = Path(destination)
    with atomic_dir(destination) as temporary:
        reconstruction.write_binary(str(temporary))
        write_json(temporary / CHECKSUMS, checksums(temporary))


@contextmanager
def quiet_colmap(level: int = 2) -> Iterator[None]:
    """Silence COLMAP's INFO logging for the duration (2 = errors only)."""
    import pycolmap

    previous = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = level
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous
