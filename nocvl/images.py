"""Image decoding with clear errors, and a background loader that overlaps I/O."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterable, Iterator, Sequence, TypeVar

import cv2
import numpy as np

from .errors import MissingFileError, NocvlError

T = TypeVar("T")


def read_image(path: Path | str, grayscale: bool = False) -> np.ndarray:
    """RGB uint8 (H, W, 3), or (H, W) when ``grayscale``."""
    path = Path(path)
    if not path.exists():
        raise MissingFileError(path, "check the dataset's image root and the image name")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if grayscale else cv2.IMREAD_COLOR)
    if image is None:
        raise NocvlError(f"{path}: cannot decode the image. Fix: replace the file with a valid JPEG/PNG")
    return image if grayscale else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def iter_images(
    root: Path, names: Iterable[str], grayscale: bool = False, prefetch: int = 4
) -> Iterator[tuple[str, np.ndarray]]:
    """Yield (name, image) in order while the next images decode in threads."""
    names = list(names)
    with ThreadPoolExecutor(max_workers=2) as pool:
        pending = [pool.submit(read_image, root / name, grayscale) for name in names[:prefetch]]
        for index, name in enumerate(names):
            image = pending[index].result()
            if index + prefetch < len(names):
                pending.append(pool.submit(read_image, root / names[index + prefetch], grayscale))
            pending[index] = None  # type: ignore[call-overload]  # free the decoded image
            yield name, image


def chunks(items: Iterable[T], size: int) -> Iterator[list[T]]:
    """Consecutive lists of ``size`` items (the last one shorter), read lazily: a model sees
    a batch while the loader decodes the next images."""
    chunk: list[T] = []
    for item in items:
        chunk.append(item)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def same_size_batches(images: Sequence[np.ndarray], size: int) -> Iterator[list[int]]:
    """Indices of ``images`` in batches of at most ``size`` images of one shape each: a
    network sees every image at its own resolution, with no padding and no cropping."""
    by_shape: dict[tuple[int, ...], list[int]] = {}
    for index, image in enumerate(images):
        by_shape.setdefault(image.shape, []).append(index)
    for indices in by_shape.values():
        yield from chunks(indices, size)
