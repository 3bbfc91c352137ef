"""LightGlue (Lindenberger et al. 2023) from kornia, with weights loaded offline.

The weights follow the features: DISK → ``disk``, ALIKED (128-D) → ``aliked``, XFeat →
LighterGlue (``xfeat``). Adaptive depth (early stopping) and width (point pruning) stay on
as the weights' authors set them: on a CPU they are most of LightGlue's speed. Pairs run
one at a time, as kornia itself runs a batch that prunes points, with each image's
tensors built once per batch and the model kept on one device in inference mode.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from importlib.metadata import version
from typing import Any

import numpy as np

from .. import weights as weight_files
from ..errors import ConfigError, UnknownNameError
from ..features.base import LocalFeatures

# LightGlue weights (kornia's preset name) → the weight file in nocvl.weights.
PRESET_WEIGHTS = {"disk": "disk-lightglue", "aliked": "aliked-lightglue", "xfeat": "xfeat-lighterglue"}
# Feature extractor name → the preset trained for its descriptors. A plug-in extractor can
# name its preset itself with a "lightglue" entry in its identity.
FEATURE_PRESETS = {
    "disk": "disk", "aliked-n16": "aliked", "aliked-n16rot": "aliked", "aliked-n32": "aliked", "xfeat": "xfeat",
}


@dataclass(frozen=True)
class LightGlueConfig:
    features: str | None = None  # disk, aliked or xfeat; default: chosen from the features' identity
    depth_confidence: float | None = None  # early stopping; None: the preset's (0.95; off for LighterGlue)
    width_confidence: float | None = None  # point pruning; None: the preset's (0.99; 0.95 for LighterGlue)
    filter_threshold: float = 0.1  # minimum match score
    weights: str | None = None  # an explicit checkpoint; default: the fetched, verified file


def preset_for(features_identity: dict[str, Any]) -> str:
    """The LightGlue weights that fit these features, or a ConfigError that says what to do."""
    name = str(features_identity.get("name"))
    preset = features_identity.get("lightglue") or FEATURE_PRESETS.get(name)
    if preset not in PRESET_WEIGHTS:
        raise ConfigError(
            f"LightGlue has no weights for {name} features; use --matcher mnn or --features disk "
            f"(LightGlue weights exist for features {', '.join(FEATURE_PRESETS)})"
        )
    return str(preset)


def rename_state_dict(state_dict: dict[str, Any], n_layers: int) -> dict[str, Any]:
    """Published checkpoints use older key names than kornia's module tree (kornia renames alike)."""
    renamed = {}
    for key, value in state_dict.items():
        key = key.removeprefix("matcher.")  # LighterGlue nests the matcher under 'matcher.'
        for i in range(n_layers):
            key = key.replace(f"self_attn.{i}.", f"transformers.{i}.self_attn.")
            key = key.replace(f"cross_attn.{i}.", f"transformers.{i}.cross_attn.")
        renamed[key] = value
    return renamed


def build_lightglue(preset: str, config: LightGlueConfig) -> Any:
    """kornia's LightGlue for ``preset`` with the verified local weights; never downloads."""
    from kornia.feature import LightGlue

    architecture = {k: v for k, v in LightGlue.features[preset].items() if k != "weights"}
    adaptive = {k: v for k in ("depth_confidence", "width_confidence") if (v := getattr(config, k)) is not None}
    model = LightGlue(features=None, **{**architecture, **adaptive, "filter_threshold": config.filter_threshold})
    name = PRESET_WEIGHTS[preset]
    result = model.load_state_dict(
        rename_state_dict(weight_files.load_state_dict(name, config.weights), model.conf.n_layers), strict=False
    )
    parameters = dict(model.named_parameters())
    missing = [key for key in result.missing_keys if key in parameters]
    if missing:
        raise weight_files.WeightsError(
            f"{weight_files.resolve(name, config.weights)} is not a LightGlue '{preset}' checkpoint "
            f"(missing {', '.join(missing[:3])}…). Fix: pass the right weights=PATH, or drop it"
        )
    return model.eval()


class LightGlueMatcher:
    def __init__(self, **options: Any):
        self.config = LightGlueConfig(**options)
        if self.config.features is not None and self.config.features not in PRESET_WEIGHTS:
            raise UnknownNameError("LightGlue weights", self.config.features, list(PRESET_WEIGHTS))
        self.preset = self.config.features
        self._model: Any = None

    def identity(self) -> dict[str, Any]:
        identity = {
            "name": "lightglue", "kornia": version("kornia"),
            **{k: v for k, v in asdict(self.config).items() if k != "weights"},
        }
        if self.preset is not None:
            identity["features"] = self.preset
            identity["weights_sha256"] = weight_files.weights_sha256(PRESET_WEIGHTS[self.preset], self.config.weights)
        return identity

    def check_features(self, features_identity: dict[str, Any]) -> None:
        """Pick the weights for these features; a missing weight file fails here, before any matching."""
        preset = preset_for(features_identity)
        if self.config.features is not None and self.config.features != preset:
            raise ConfigError(
                f"LightGlue weights '{self.config.features}' do not fit {features_identity.get('name')} "
                f"features, which need '{preset}'. Fix: drop the features option or set features={preset}"
            )
        weight_files.resolve(PRESET_WEIGHTS[preset], self.config.weights)
        if preset != self.preset:
            self.preset, self._model = preset, None

    def model(self) -> Any:
        if self.preset is None:
            raise ConfigError(
                "LightGlue does not know which weights to use: call check_features(features.identity()) "
                "first, or pass features=disk|aliked|xfeat"
            )
        if self._model is None:
            from ..features.learned import configure_torch_threads

            configure_torch_threads()
            self._model = build_lightglue(self.preset, self.config)
        return self._model

    def match(
        self, pairs: list[tuple[LocalFeatures, LocalFeatures]]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        import torch

        model = self.model()
        prepared: dict[int, dict[str, Any]] = {}  # one image appears in many pairs of a batch

        def inputs(features: LocalFeatures) -> dict[str, Any]:
            if id(features) not in prepared:
                prepared[id(features)] = {
                    "keypoints": torch.from_numpy(features.keypoints)[None],
                    "descriptors": torch.from_numpy(features.descriptors)[None],
                    "image_size": torch.tensor([features.image_size], dtype=torch.float32),
                }
            return prepared[id(features)]

        results = []
        with torch.inference_mode():
            for f0, f1 in pairs:
                if len(f0) == 0 or len(f1) == 0:
                    results.append((np.full(len(f0), -1, np.int32), np.zeros(len(f0), np.float32)))
                    continue
                out = model({"image0": inputs(f0), "image1": inputs(f1)})
                results.append((
                    out["matches0"][0].numpy().astype(np.int32),
                    out["matching_scores0"][0].float().numpy().astype(np.float32),
                ))
        return results
