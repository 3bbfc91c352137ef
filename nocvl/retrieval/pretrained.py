"""What the retrievers that run one released network file share (BoQ, AnyLoc): checking their
options, finding the file, and the torchvision-style input tensors their authors feed.

Their authors preprocess with torchvision on tensors (``ToTensor`` → ``Resize`` → ``Normalize``);
nocvl does the same arithmetic in plain torch so the descriptors match without torchvision.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..checkpoints import require_file
from ..devices import check_precision
from ..errors import ConfigError, MissingFileError
from ..options import from_options
from ..weights import checkpoint_dir

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class RetrieverConfig(Protocol):
    """What :func:`config_from` checks on a (frozen) config dataclass."""

    @property
    def weights(self) -> str | None: ...

    @property
    def random_init(self) -> bool: ...

    @property
    def precision(self) -> str: ...


Config = TypeVar("Config", bound=RetrieverConfig)
Network = TypeVar("Network", bound=nn.Module)


def config_from(cls: type[Config], options: Mapping[str, Any], component: str) -> Config:
    """``cls(**options)`` for a retriever config dataclass with ``weights``, ``random_init`` and
    ``precision`` fields; an unknown option or a contradiction is one :class:`ConfigError`."""
    config = from_options(cls, options, f"--retrieval-opt of {component}")
    if config.random_init and config.weights:
        raise ConfigError(f"{component}: give either weights=PATH or random_init=true, not both")
    check_precision(config.precision, component)
    return config


def released_file(weights: str | None, asset: str, url: str, what: str) -> Path:
    """The network file to load: ``weights`` when given, else the release asset in the torch
    hub cache (where ``torch.hub.load_state_dict_from_url`` puts it), else one error that
    names the URL and where to put the file (nocvl never downloads)."""
    if weights:
        return require_file(weights, what, url)
    cached = checkpoint_dir() / asset
    if cached.is_file():
        return cached
    raise MissingFileError(
        cached,
        f"nocvl does not download: fetch {url} on a machine with network access and put it at "
        f"{cached}, or pass --weights PATH",
    )


def build_network(factory: Callable[[], Network], random_init: bool, seed: int) -> Network:
    """``factory()`` with seeded random weights (the global RNG untouched) when ``random_init``,
    else on the meta device: :func:`load_weights` then gives it every tensor, so no parameter
    (1.1 B for ViT-G) is initialised only to be overwritten."""
    if not random_init:
        with torch.device("meta"):
            return factory()
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return factory()


def load_weights(network: nn.Module, state: Mapping[str, torch.Tensor]) -> None:
    """``state`` (already checked with :func:`~nocvl.checkpoints.check_fits`) as the tensors of
    a network built by :func:`build_network`."""
    network.load_state_dict(state, strict=True, assign=True)


def to_unit_tensor(image: np.ndarray, device: torch.device) -> torch.Tensor:
    """RGB uint8 (H, W, 3) → float (3, H, W) in [0, 1]: torchvision's ``ToTensor``."""
    return torch.from_numpy(np.ascontiguousarray(image)).to(device).permute(2, 0, 1).float().div_(255.0)


def normalise(x: torch.Tensor) -> torch.Tensor:
    """(…, 3, H, W) with ImageNet's channel mean and std: torchvision's ``Normalize``."""
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(3, 1, 1)
    return (x - mean) / std


def resize_bicubic(x: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(3, H, W) float → (3, height, width): torchvision's tensor ``Resize`` with bicubic
    interpolation and antialiasing (its default since 0.17); the same size is left as it is."""
    if tuple(x.shape[-2:]) == (height, width):
        return x
    return F.interpolate(x[None], size=(height, width), mode="bicubic", align_corners=False, antialias=True)[
        0
    ]
