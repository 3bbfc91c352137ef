"""Step: the night queries translated to day style before global retrieval → translated-<translator>-<hash>/.

NocPlace's tables have an "EigenPlaces + ToDay GAN" row: ToDayGAN (Anoosheh et al., ICRA 2019)
translates each night query to day style and the day-trained retriever describes the
translation. ToDayGAN's paper uses the translations for image retrieval only, and NocPlace
names it a retrieval-phase method; so here only the global descriptors see them. Local
features, query matching and localization read the original query images: a keypoint on a
hallucinated day image (at ToDayGAN's 512 px) is no measurement of the real one.

Which queries are night is decided as for partial divide-and-conquer
(:func:`nocvl.retrieval.pdc.route_queries`: the dataset's condition, else the sun's elevation,
else brightness). Each translation is written atomically under the run cache, in a folder
named by the hash of the translator's identity (its weights' sha256) and of the image files
(:meth:`~nocvl.workspace.Workspace.translated_queries`), as ``<query name>.png`` (lossless, as
ToDayGAN's ``test.py`` saves them); an interrupted run keeps the finished images and
translates the rest.

:func:`translate_folder` is the resumable loop ``nocvl translate`` runs on folders of day
images too.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from tqdm import tqdm

from ..datasets.base import Dataset
from ..datasets.colmap_scene import list_images
from ..errors import ConfigError, MissingFileError, NocvlError
from ..images import chunks, iter_images
from ..io.atomic import atomic_path, write_json
from ..workspace import Workspace
from .base import StepResult

logger = logging.getLogger(__name__)

MANIFEST = "translation.json"
JPEG_QUALITY = 95
SUFFIX = ".png"  # a translated query is <query name>.png
IMAGES_PER_CALL = 4


class Translator(Protocol):
    @property
    def keeps_size(self) -> bool:
        """Whether every output has its input's size (ToDayGAN's has the network's)."""

    def identity(self) -> dict[str, Any]:
        """Everything the output depends on (checked when a translation resumes)."""

    def translate(self, images: list[np.ndarray], names: list[str]) -> list[np.ndarray]:
        """RGB uint8 images → translated RGB uint8 images."""


def check_manifest(dst: Path, identity: dict[str, Any], overwrite: bool) -> None:
    path = dst / MANIFEST
    if path.exists() and not overwrite:
        found = json.loads(path.read_text())
        if found != json.loads(json.dumps(identity)):
            raise NocvlError(
                f"{path}: {dst} holds a translation by another translator ({found.get('name')}). "
                "Fix: translate into another folder, or pass --overwrite to redo it"
            )
    write_json(path, identity)


def write_image(path: Path, image: np.ndarray) -> None:
    """Atomically, in the format the suffix names (JPEG quality 95)."""
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if path.suffix.lower() in (".jpg", ".jpeg") else []
    ok, data = cv2.imencode(path.suffix, cv2.cvtColor(image, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise NocvlError(f"{path}: cannot encode the translated image. Fix: use a .jpg or .png name")
    with atomic_path(path) as temporary:
        temporary.write_bytes(data.tobytes())


def translate_folder(
    translator: Translator,
    src: Path | str,
    dst: Path | str,
    batch_size: int = 8,
    names: Sequence[str] | None = None,
    overwrite: bool = False,
    suffix: str = "",
) -> int:
    """Translate every image under ``src`` (or the given ``names``) not yet under ``dst``
    (as ``dst / (name + suffix)``); returns how many were written."""
    src, dst = Path(src), Path(dst)
    if not src.is_dir():
        raise MissingFileError(src, "pass the folder of day images to translate")
    if src.resolve() == dst.resolve():
        raise ConfigError(f"translating {src} into itself would overwrite the day images: pass another DST")
    names = list(names) if names is not None else list_images(src, ".")
    if not names:
        raise MissingFileError(src / "*.jpg", "the folder holds no .jpg/.png images")
    dst.mkdir(parents=True, exist_ok=True)
    check_manifest(dst, translator.identity(), overwrite)
    todo = [name for name in names if overwrite or not (dst / f"{name}{suffix}").exists()]
    loaded = tqdm(iter_images(src, todo), total=len(todo), desc="translate", unit="img", leave=False)
    for batch in chunks(loaded, batch_size):
        outputs = translator.translate([image for _, image in batch], [name for name, _ in batch])
        for (name, image), output in zip(batch, outputs):
            if translator.keeps_size and output.shape != image.shape:
                raise NocvlError(
                    f"the translator changed the size of {name} from {image.shape} to {output.shape}"
                )
            write_image(dst / f"{name}{suffix}", output)
    return len(todo)


@dataclass(frozen=True)
class TranslatedQueries(StepResult):
    """Where each night query's translation is (``path``: their folder), and which translator
    made it."""

    files: dict[str, Path]  # night query name → its translation (absolute)
    identity: dict[str, Any]  # the translator's


def translate_queries(
    dataset: Dataset, translator: Translator | None, workspace: Workspace
) -> TranslatedQueries | None:
    """Step: translate the night queries not yet in the cache; None without a translator."""
    if translator is None:
        return None
    from ..retrieval.pdc import route_queries

    routes = route_queries(dataset.queries, dataset.image_root)
    night = [query.name for query in dataset.queries if routes[query.name].is_night]
    identity = translator.identity()
    folder = workspace.translated_queries(identity)
    computed = (
        translate_folder(translator, dataset.image_root, folder, IMAGES_PER_CALL, night, suffix=SUFFIX)
        if night
        else 0
    )
    logger.info(
        "query translation (%s): %d night queries described from their day-style translation, "
        "%d day queries as they are; local features and localization use the original images",
        identity.get("name"),
        len(night),
        len(dataset.queries) - len(night),
    )
    files = {name: (folder / f"{name}{SUFFIX}").resolve() for name in night}
    return TranslatedQueries(folder, computed, len(night), files=files, identity=identity)
