"""Image translators: day → night (CUT / NEG-CUT, photometric) and night → day (ToDayGAN).

``nocvl translate`` walks a folder of day images and writes each one's night version under
the same relative name (:func:`~nocvl.steps.translation.translate_folder`: atomic, resumable,
refusing to mix two translators in one folder). ``nocvl run/vpr --query-translation`` uses
the same loop on the night queries (:mod:`nocvl.steps.translation`). The translators here are
what those loops call: :func:`make_translator` builds one by name.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ComponentConfig
from ..errors import ConfigError
from ..images import same_size_batches
from ..options import check_options
from ..steps.translation import Translator, translate_folder
from .photometric import PhotometricConfig, image_rng, night_style

__all__ = ["make_translator", "query_translator", "translate_folder", "Translator"]
TRANSLATORS = ("cut", "photometric", "todaygan")


@dataclass
class PhotometricTranslator:
    config: PhotometricConfig = PhotometricConfig()
    keeps_size = True

    def identity(self) -> dict[str, Any]:
        return self.config.identity()

    def translate(self, images: list[np.ndarray], names: list[str]) -> list[np.ndarray]:
        return [
            night_style(image, image_rng(self.config.seed, name), self.config)
            for image, name in zip(images, names)
        ]


class GeneratorTranslator:
    """What the CUT and ToDayGAN translators share: images of one size batched together, RGB
    uint8 → [−1, 1] as torchvision's ``ToTensor`` + ``Normalize(0.5, 0.5)`` give it (``x / 127.5
    − 1`` is the same float32 number: the factors of 2 are exact), the generator, its tanh
    output back on [0, 255]."""

    network: Any  # a torch.nn.Module
    device: str
    keeps_size = True

    def prepare(self, image: np.ndarray) -> np.ndarray:
        """The image the network sees."""
        return image

    def forward(self, batch: Any) -> Any:
        """(B, 3, H, W) in [−1, 1] → (B, 3, H', W') in [−1, 1]."""
        return self.network(batch)

    def to_uint8(self, pixels: np.ndarray) -> np.ndarray:
        return np.rint(pixels).astype(np.uint8)

    def pixels(self, images: list[np.ndarray]) -> list[np.ndarray]:
        """Each output as float32 (H', W', 3) on [0, 255], before it is made uint8."""
        import torch

        inputs = [self.prepare(image) for image in images]
        outputs: dict[int, np.ndarray] = {}
        with torch.inference_mode():
            for indices in same_size_batches(inputs, len(inputs)):
                batch = torch.from_numpy(np.stack([inputs[i] for i in indices])).permute(0, 3, 1, 2)
                fake = self.forward(batch.to(self.device).float().div_(127.5).sub_(1.0))
                values = ((fake.clamp(-1, 1) + 1) * 127.5).permute(0, 2, 3, 1).cpu().numpy()
                outputs.update(zip(indices, values))
        return [outputs[i] for i in range(len(images))]

    def translate(self, images: list[np.ndarray], names: list[str]) -> list[np.ndarray]:
        return [self.to_uint8(pixels) for pixels in self.pixels(images)]


class CutTranslator(GeneratorTranslator):
    """A CUT / NEG-CUT generator checkpoint applied at each image's own size (reflection-
    padded to a multiple of 4, then cropped back), equal sizes batched together."""

    def __init__(self, weights: Path | str, options: dict[str, Any] | None = None, device: str = "cpu"):
        from ..weights import sha256_of
        from .generator import generator_config, load_generator

        self.config = generator_config(options or {})
        self.weights = Path(weights)
        self.network = load_generator(self.weights, self.config).to(device)
        self.sha256 = sha256_of(self.weights)
        self.device = device

    def identity(self) -> dict[str, Any]:
        return {
            "name": "cut",
            "generator": "CUT ResnetGenerator",
            "config": asdict(self.config),
            "weights_sha256": self.sha256,
            "normalisation": {"mean": 0.5, "std": 0.5},
        }

    def forward(self, batch: Any) -> Any:
        import torch

        h, w = batch.shape[-2:]
        pad_h, pad_w = -h % 4, -w % 4
        if pad_h or pad_w:
            batch = torch.nn.functional.pad(batch, (0, pad_w, 0, pad_h), mode="reflect")
        return self.network(batch)[:, :, :h, :w]


class TodayGanTranslator(GeneratorTranslator):
    """ToDayGAN's released generator, night → day, run as its ``test.py`` runs it: each image
    resized (shorter side ``load_size``, bicubic), the night encoder and the day decoder, the
    output truncated to uint8 (``util.tensor2im``). The output has the network's size (the
    resized image, rounded up to a multiple of 4), not the input's."""

    keeps_size = False

    def __init__(self, weights: Path | str, options: dict[str, Any] | None = None, device: str = "cpu"):
        from ..weights import sha256_of
        from .todaygan import load_todaygan, todaygan_config

        self.config = todaygan_config(options or {})
        network, self.files = load_todaygan(weights, self.config)
        self.network = network.to(device)
        self.sha256 = {"encoder": sha256_of(self.files.encoder), "decoder": sha256_of(self.files.decoder)}
        self.device = device

    def identity(self) -> dict[str, Any]:
        config = {k: v for k, v in asdict(self.config).items() if k != "epoch"}  # the files say which
        return {
            "name": "todaygan",
            "generator": "ToDayGAN ResnetGenEncoder + ResnetGenDecoder",
            "architecture": asdict(self.network.arch),
            "config": config,
            "files": {"encoder": self.files.encoder.name, "decoder": self.files.decoder.name},
            "weights_sha256": self.sha256,
            "normalisation": {"mean": 0.5, "std": 0.5},
        }

    def prepare(self, image: np.ndarray) -> np.ndarray:
        from .todaygan import resized

        return resized(image, self.config.load_size)

    def to_uint8(self, pixels: np.ndarray) -> np.ndarray:
        return pixels.astype(np.uint8)  # truncated, as tensor2im's astype


def make_translator(
    kind: str, weights: str | None = None, options: dict[str, Any] | None = None, device: str = "cpu"
) -> Translator:
    """``cut`` or ``todaygan`` (a generator checkpoint), or ``photometric`` (no weights)."""
    options = dict(options or {})
    if kind == "photometric":
        if weights:
            raise ConfigError(
                "--generator photometric takes no --weights; use --generator cut for a checkpoint"
            )
        check_options(PhotometricConfig, options, "--generator-opt of photometric")
        tuples: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in options.items()}
        return PhotometricTranslator(PhotometricConfig(**tuples))
    if kind == "cut":
        if not weights:
            raise ConfigError("--generator cut needs --weights latest_net_G.pth (a CUT/NEG-CUT checkpoint)")
        return CutTranslator(weights, options, torch_device(device))
    if kind == "todaygan":
        if not weights:
            raise ConfigError(
                "todaygan needs its weights: the released checkpoint folder (150_net_G0.pth … 150_net_G3.pth)"
            )
        return TodayGanTranslator(weights, options, torch_device(device))
    raise ConfigError(f"unknown translator '{kind}'; valid: {', '.join(TRANSLATORS)}")


def torch_device(device: str) -> str:
    from ..devices import resolve_device

    return str(resolve_device(device))


def query_translator(translation: ComponentConfig | None) -> Translator | None:
    """The translator of ``--query-translation`` (its options: ``weights``, ``device`` and the
    translator's own), or None."""
    if translation is None:
        return None
    options = dict(translation.options)
    weights, device = options.pop("weights", None), options.pop("device", "cpu")
    if not weights:
        raise ConfigError(
            f"--query-translation {translation.name} needs --translation-weights: "
            + ("ToDayGAN's checkpoint folder" if translation.name == "todaygan" else "the generator file")
        )
    return make_translator(translation.name, weights, options, device)
