"""CUT's ResNet generator (Park et al., ECCV 2020), as NEG-CUT and NocPlace use it for day→night.

``resnet_9blocks``, ngf 64, instance norm without affine parameters (so no norm keys),
reflection padding, anti-aliased down-sampling (stride-1 conv, then a blur-pool with a
3×3 binomial filter) and up-sampling (a transposed blur with a 4×4 binomial filter,
then a conv). Every layer sits in one ``nn.Sequential`` called ``model`` at CUT's
indices, and the blur filters are persistent buffers (``model.7.filt`` …), so a
``latest_net_G.pth`` written by CUT's ``save_networks`` loads with ``strict=True``.
Inputs are RGB in [−1, 1] (mean 0.5, std 0.5); outputs are tanh, in [−1, 1].
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..checkpoints import CheckpointError, listing
from ..errors import MissingFileError
from ..options import from_options

DOWNSAMPLINGS = 2  # so height and width must be multiples of 4


def binomial_filter(size: int) -> torch.Tensor:
    """(size, size) outer product of a binomial row, summing to one (float32, as CUT's)."""
    row = torch.tensor([math.comb(size - 1, k) for k in range(size)], dtype=torch.float32)
    kernel = row[:, None] * row[None, :]
    return kernel / kernel.sum()


class Downsample(nn.Module):
    """Blur-pool: reflection padding, a depthwise binomial blur, stride 2."""

    filt: torch.Tensor  # a buffer: (channels, 1, size, size)

    def __init__(self, channels: int, size: int = 3, stride: int = 2):
        super().__init__()
        self.stride = stride
        left, right = (size - 1) // 2, -(-(size - 1) // 2)
        self.pad = nn.ReflectionPad2d((left, right, left, right))
        self.register_buffer("filt", binomial_filter(size)[None, None].repeat(channels, 1, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv2d(self.pad(x), self.filt, stride=self.stride, groups=x.shape[1])


class Upsample(nn.Module):
    """Anti-aliased ×2: replication padding, a depthwise transposed binomial blur, cropped."""

    filt: torch.Tensor  # a buffer: (channels, 1, size, size)

    def __init__(self, channels: int, size: int = 4, stride: int = 2):
        super().__init__()
        self.size, self.stride = size, stride
        self.pad = nn.ReplicationPad2d(1)
        self.register_buffer(
            "filt", (binomial_filter(size) * stride**2)[None, None].repeat(channels, 1, 1, 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.conv_transpose2d(
            self.pad(x), self.filt, stride=self.stride, padding=1 + (self.size - 1) // 2, groups=x.shape[1]
        )[:, :, 1:, 1:]
        return out if self.size % 2 else out[:, :, :-1, :-1]


def norm(channels: int) -> nn.Module:
    return nn.InstanceNorm2d(channels, affine=False, track_running_stats=False)


def relu() -> nn.Module:
    return nn.ReLU(True)


Activation = Callable[[], nn.Module]  # CUT: ReLU; ToDayGAN (ComboGAN): PReLU, whose one weight is a key


def stem(ngf: int, activation: Activation = relu) -> list[nn.Module]:
    """Indices 0–3 of a Johnson-style ResNet generator: pad 3, conv 7×7 (3 → ngf), norm, activation."""
    return [nn.ReflectionPad2d(3), nn.Conv2d(3, ngf, 7, bias=True), norm(ngf), activation()]


def strided_down(cin: int, cout: int, activation: Activation = relu) -> list[nn.Module]:
    """Conv 3×3 stride 2 (padding 1: H → ⌈H/2⌉), norm, activation."""
    return [nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=True), norm(cout), activation()]


def head(ngf: int) -> list[nn.Module]:
    """The last layers: pad 3, conv 7×7 (ngf → 3), tanh (outputs in [−1, 1])."""
    return [nn.ReflectionPad2d(3), nn.Conv2d(ngf, 3, 7), nn.Tanh()]


class ResnetBlock(nn.Module):
    """x + (pad, conv3×3, norm, activation, pad, conv3×3, norm)(x); keys ``conv_block.{1,5}.*``
    (and ``conv_block.3.weight`` for a PReLU)."""

    def __init__(self, dim: int, activation: Activation = relu):
        super().__init__()
        self.conv_block = nn.Sequential(
            nn.ReflectionPad2d(1),
            nn.Conv2d(dim, dim, 3, bias=True),
            norm(dim),
            activation(),
            nn.ReflectionPad2d(1),
            nn.Conv2d(dim, dim, 3, bias=True),
            norm(dim),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv_block(x)


@dataclass(frozen=True)
class GeneratorConfig:
    ngf: int = 64
    n_blocks: int = 9  # resnet_9blocks; 6 for CUT's resnet_6blocks
    antialias: bool = True  # False: CUT's --no_antialias (strided conv down-sampling)
    antialias_up: bool = True  # False: CUT's --no_antialias_up (transposed conv up-sampling)


class ResnetGenerator(nn.Module):
    """CUT's ``ResnetGenerator`` (3 → 3 channels) with CUT's module indices."""

    def __init__(self, config: GeneratorConfig = GeneratorConfig()):
        super().__init__()
        ngf = config.ngf
        layers = stem(ngf)
        for i in range(DOWNSAMPLINGS):
            cin, cout = ngf * 2**i, ngf * 2 ** (i + 1)
            if config.antialias:
                layers += [
                    nn.Conv2d(cin, cout, 3, stride=1, padding=1, bias=True),
                    norm(cout),
                    nn.ReLU(True),
                    Downsample(cout),
                ]
            else:
                layers += strided_down(cin, cout)
        layers += [ResnetBlock(ngf * 2**DOWNSAMPLINGS) for _ in range(config.n_blocks)]
        for i in range(DOWNSAMPLINGS):
            cin, cout = ngf * 2 ** (DOWNSAMPLINGS - i), ngf * 2 ** (DOWNSAMPLINGS - i - 1)
            if config.antialias_up:
                layers += [
                    Upsample(cin),
                    nn.Conv2d(cin, cout, 3, stride=1, padding=1, bias=True),
                    norm(cout),
                    nn.ReLU(True),
                ]
            else:
                layers += [
                    nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1, bias=True),
                    norm(cout),
                    nn.ReLU(True),
                ]
        layers += head(ngf)
        self.model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


def guess_config(state: Mapping[str, torch.Tensor]) -> GeneratorConfig | None:
    """The generator configuration a CUT state dict was saved from, when it is one."""
    first = state.get("model.1.weight")
    if first is None or first.ndim != 4:
        return None
    ngf = first.shape[0]
    blocks = {key.split(".")[1] for key in state if ".conv_block." in key}
    antialias = "model.7.filt" in state
    up_filters = sum(1 for key in state if key.endswith(".filt")) - (2 if antialias else 0)
    return GeneratorConfig(ngf, len(blocks), antialias, up_filters > 0)


def load_generator(path: Path | str, config: GeneratorConfig = GeneratorConfig()) -> ResnetGenerator:
    """A CUT / NEG-CUT ``latest_net_G.pth`` in a generator, loaded with ``strict=True``."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(
            path, "pass the generator's latest_net_G.pth (CUT/NEG-CUT checkpoints/<name>/)"
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for a corrupt or foreign file
        raise CheckpointError(
            f"{path}: cannot be read as a torch state dict ({type(error).__name__}: {error}). "
            "Fix: pass the latest_net_G.pth that CUT's save_networks wrote"
        ) from None
    if not isinstance(state, Mapping):
        raise CheckpointError(f"{path}: holds no state dict. Fix: pass CUT's latest_net_G.pth")
    state = {key.removeprefix("module."): value for key, value in state.items()}  # a DataParallel save
    generator = ResnetGenerator(config)
    expected = generator.state_dict()
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    mismatched = [k for k in expected if k in state and state[k].shape != expected[k].shape]
    if missing or unexpected or mismatched:
        guess = guess_config(state)
        problems = (
            ([f"missing keys {listing(missing)}"] if missing else [])
            + ([f"unexpected keys {listing(unexpected)}"] if unexpected else [])
            + ([f"{mismatched[0]} has shape {tuple(state[mismatched[0]].shape)}"] if mismatched else [])
        )
        fix = (
            f"it looks like ngf={guess.ngf} n_blocks={guess.n_blocks} antialias={guess.antialias} "
            f"antialias_up={guess.antialias_up}: pass those --generator-opt values"
            if guess and guess != config
            else "pass a generator saved by CUT/NEG-CUT with --netG resnet_9blocks (or give its --generator-opt)"
        )
        raise CheckpointError(
            f"{path} does not fit CUT's ResnetGenerator {config}: {'; '.join(problems)}. Fix: {fix}"
        )
    generator.load_state_dict(state, strict=True)
    return generator.eval()


def generator_config(options: Mapping[str, Any]) -> GeneratorConfig:
    """``--generator-opt`` values as a configuration; unknown names and values of the wrong
    type are a clear error."""
    return from_options(GeneratorConfig, options, "--generator-opt of cut")
