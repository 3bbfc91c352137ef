"""AdaLAM (Cavalli et al. 2020): nearest neighbours filtered by local affine consistency.

kornia's implementation, fed each keypoint's scale and orientation where the features
carry them (SIFT's ``scales`` and ``oris`` extras); for features without them (DISK,
ALIKED, XFeat) those two checks are off and the local affine fits alone decide. AdaLAM's
RANSAC draws from torch's global generator, so every pair runs in a forked generator
state under a fixed seed: its matches depend neither on the order of pairs nor on what
ran before. On a GPU (``device``, see :mod:`nocvl.devices`) the RANSAC draws come from that
device's generator, another random stream than the CPU's, so a non-CPU device type is part
of the identity: unlike the networks, AdaLAM's matches differ by more than rounding.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..devices import resolve_device
from ..features.base import LocalFeatures
from ..options import from_options


@dataclass(frozen=True)
class AdalamConfig:
    area_ratio: float = 100  # image area / seed circle area: more, smaller neighbourhoods
    search_expansion: float = 4
    ransac_iters: int = 128
    min_inliers: int = 6
    min_confidence: float = 200
    orientation_difference_threshold: float | None = 30  # degrees; used where features have orientations
    scale_rate_threshold: float | None = 1.5  # used where features have scales
    detected_scale_rate_threshold: float = 5
    refit: bool = True
    force_seed_mnn: bool = True
    # When no seed survives, kornia returns plain ratio-test matches (ratio <= 0.95). On a
    # retrieved image that shares nothing with the query those are all wrong: at night on
    # the synthetic city DISK gave ~450 such matches, 0.4% of them correct. Off: no matches.
    ratio_test_fallback: bool = False
    seed: int = 0


def has_scale_orientation(features: LocalFeatures) -> bool:
    return "scales" in features.extras and "oris" in features.extras


class AdalamMatcher:
    def __init__(self, device: str = "auto", **options: Any):
        self.config = from_options(AdalamConfig, options, "--matcher-opt of adalam")
        self.device = resolve_device(device)

    def identity(self) -> dict[str, Any]:
        from importlib.metadata import version

        rng = {} if self.device.type == "cpu" else {"random_draws_on": self.device.type}
        return {"name": "adalam", "kornia": version("kornia"), **asdict(self.config), **rng}

    def check_features(self, features_identity: dict[str, Any]) -> None:
        """Any descriptor works; scales and orientations are used when present."""

    def _kornia_config(self, geometry: bool) -> dict[str, Any]:
        config = {k: v for k, v in asdict(self.config).items() if k not in ("seed", "ratio_test_fallback")}
        if not geometry:
            config["orientation_difference_threshold"] = None
            config["scale_rate_threshold"] = None
        return {**config, "device": self.device}

    def match(self, pairs: list[tuple[LocalFeatures, LocalFeatures]]) -> list[tuple[np.ndarray, np.ndarray]]:
        import torch
        from kornia.feature.adalam import AdalamFilter

        # kornia's AdalamConfig stub is wrong: its TypedDict types the thresholds int, yet kornia
        # documents None as "test off" and computes with floats (area_ratio=100.0 works the same)
        filters = {
            geometry: AdalamFilter(self._kornia_config(geometry))  # type: ignore[arg-type]
            for geometry in (False, True)
        }
        results = []
        with torch.inference_mode():
            for f0, f1 in pairs:
                n0 = len(f0)
                matches0, scores0 = np.full(n0, -1, np.int32), np.zeros(n0, np.float32)
                if n0 >= 2 and len(f1) >= 2:
                    geometry = has_scale_orientation(f0) and has_scale_orientation(f1)
                    index = self._match_pair(filters[geometry], f0, f1, geometry)
                    matches0[index[:, 0]] = index[:, 1]
                    # The stored score is the descriptor similarity, as for mutual NN.
                    scores0[index[:, 0]] = np.einsum(
                        "ij,ij->i", f0.descriptors[index[:, 0]], f1.descriptors[index[:, 1]]
                    )
                results.append((matches0, scores0))
        return results

    def _match_pair(self, adalam: Any, f0: LocalFeatures, f1: LocalFeatures, geometry: bool) -> np.ndarray:
        """(K, 2) index pairs that AdaLAM keeps."""
        import torch

        def tensor(array: np.ndarray) -> Any:
            return torch.from_numpy(np.ascontiguousarray(array, np.float32)).to(self.device)

        extras: dict[str, Any] = {}
        if geometry:
            extras = {
                "o1": tensor(np.rad2deg(f0.extras["oris"])),
                "o2": tensor(np.rad2deg(f1.extras["oris"])),
                "s1": tensor(f0.extras["scales"]),
                "s2": tensor(f1.extras["scales"]),
            }
        with torch.random.fork_rng(devices=[self.device] if self.device.type == "cuda" else []):
            torch.manual_seed(self.config.seed)
            index, inverse_confidence = adalam.match_and_filter(
                tensor(f0.keypoints),
                tensor(f1.keypoints),
                tensor(f0.descriptors),
                tensor(f1.descriptors),
                im1shape=f0.image_size[::-1],
                im2shape=f1.image_size[::-1],
                return_dist=True,
                **extras,
            )
        if not self.config.ratio_test_fallback:
            # A local RANSAC accepted a match only at confidence >= min_confidence; the
            # fallback's scores are ratios, far above 1 / min_confidence.
            index = index[inverse_confidence.reshape(-1) <= 1.0 / self.config.min_confidence]
        return index.cpu().numpy().astype(np.int64).reshape(-1, 2)
