"""LightGlue (Lindenberger et al. 2023) from kornia, with weights loaded offline.

The weights follow the features: DISK → ``disk``, ALIKED (128-D) → ``aliked``, XFeat →
LighterGlue (``xfeat``). Adaptive depth (early stopping) and width (point pruning) stay on
as the weights' authors set them: on a CPU they are most of LightGlue's speed.

Pairs run one at a time, as kornia itself runs a batch that prunes points, through
:class:`LightGlueRunner`: kornia's forward, step for step, except that what depends on one
image only — normalised keypoints, positional encoding, input projection and the first
layer's self-attention — is computed once per image and reused by every pair that image
is in (a query is matched to all its retrieved images), which gives the same matches as
kornia's forward. ``workers=N`` runs the pairs of a batch in N processes of one torch
thread each: on a small CPU, LightGlue's many small ops scale badly across threads.
``db_3d_only=true`` asks the pipeline to give query ↔ database matching only the database
keypoints that carry a 3-D point of the reference model (the only ones that can become
2D–3D correspondences); matches still index the original keypoints.
"""

from __future__ import annotations

import hashlib
import os
import weakref
from collections import OrderedDict
from dataclasses import asdict, dataclass
from importlib.metadata import version
from typing import Any, NamedTuple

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
    # Query ↔ database matching sees only the database keypoints with a 3-D point (the
    # pipeline passes them); part of the identity, since the query matches change.
    db_3d_only: bool = False
    # Processes that match the pairs of a batch, each with cores // workers torch threads;
    # 1: in this process, on every core (see configure_torch_threads); None: one process per
    # NOCVL_THREADS (default 1) cores, at most 4, for calls of 16 pairs or more (a batch of
    # the matching step). Not part of the identity: the matches do not depend on it.
    workers: int | None = None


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


class PreparedImage(NamedTuple):
    """What LightGlue computes from one image alone, before the two images meet."""

    encoding: Any  # rotary positional encoding (2, 1, 1, N, head_dim)
    self0: Any  # descriptors after the first layer's self-attention (1, N, D)


def _content_key(features: LocalFeatures) -> bytes:
    """A digest of what LightGlue reads: the same features give the same key in any process."""
    digest = hashlib.sha1(np.asarray(features.image_size, np.int64).tobytes())
    digest.update(np.ascontiguousarray(features.keypoints, np.float32).data)
    digest.update(np.ascontiguousarray(features.descriptors, np.float32).data)
    return digest.digest()


class LightGlueRunner:
    """kornia's ``LightGlue._forward`` for one pair (no padding, no mixed precision), with
    each image's :class:`PreparedImage` kept for the next pairs it is in (LRU).

    Layer 0's self-attention of an image reads that image only, so computing it once per
    image changes no number; every other step is kornia's, in kornia's order: cross-attention
    of layer 0, then full layers, early stopping on token confidence counted against all
    m + n points, and point pruning after each layer but the last."""

    def __init__(self, model: Any, capacity: int = 16):
        conf = model.conf
        if conf.add_scale_ori or conf.add_laf or conf.mp:
            raise ConfigError("LightGlueRunner runs LightGlue without scales, orientations, LAFs or "
                              "mixed precision (the disk, aliked and xfeat presets)")
        self.model = model
        self.capacity = capacity
        self._prepared: OrderedDict[bytes, PreparedImage] = OrderedDict()

    def prepare(self, features: LocalFeatures) -> PreparedImage:
        import torch
        from kornia.feature.lightglue import normalize_keypoints

        key = _content_key(features)
        if key in self._prepared:
            self._prepared.move_to_end(key)
            return self._prepared[key]
        model = self.model
        keypoints = torch.from_numpy(np.ascontiguousarray(features.keypoints, np.float32))[None]
        size = torch.tensor([features.image_size], dtype=torch.float32)
        normalized = normalize_keypoints(keypoints, size).clone()
        if not bool(((normalized >= -1) & (normalized <= 1)).all()):
            raise ConfigError(
                f"keypoints outside their image of size {features.image_size} (width, height): LightGlue "
                "needs keypoints in original-image pixels and the size of that image")
        descriptors = torch.from_numpy(np.ascontiguousarray(features.descriptors, np.float32))[None]
        descriptors = model.input_proj(descriptors)
        encoding = model.posenc(normalized.to(model.posenc.Wr.weight.dtype))
        prepared = PreparedImage(encoding, model.transformers[0].self_attn(descriptors, encoding))
        self._prepared[key] = prepared
        if len(self._prepared) > self.capacity:
            self._prepared.popitem(last=False)
        return prepared

    def match(self, f0: LocalFeatures, f1: LocalFeatures) -> tuple[np.ndarray, np.ndarray]:
        """(matches0 int32 (M,), matching_scores0 float32 (M,)), as kornia's matches0 and
        matching_scores0 of the pair."""
        import torch
        from kornia.feature.lightglue import filter_matches

        m, n = len(f0), len(f1)
        matches0, scores0 = np.full(m, -1, np.int32), np.zeros(m, np.float32)
        if m == 0 or n == 0:
            return matches0, scores0
        model, conf = self.model, self.model.conf
        with torch.inference_mode():
            p0, p1 = self.prepare(f0), self.prepare(f1)
            desc0, desc1, encoding0, encoding1 = p0.self0, p1.self0, p0.encoding, p1.encoding
            ind0, ind1 = torch.arange(m), torch.arange(n)
            do_early_stop = conf.depth_confidence > 0
            do_point_pruning = conf.width_confidence > 0
            pruning_th = model.pruning_min_kpts(desc0.device)
            token0 = token1 = None
            for i in range(conf.n_layers):
                layer = model.transformers[i]
                if i == 0:  # the self-attention of layer 0 is in the prepared images
                    desc0, desc1 = layer.cross_attn(desc0, desc1)
                else:
                    desc0, desc1 = layer(desc0, desc1, encoding0, encoding1)
                if i == conf.n_layers - 1:
                    continue
                if do_early_stop:
                    token0, token1 = model.token_confidence[i](desc0, desc1)
                    if model.check_if_stop(token0[..., :m], token1[..., :n], i, m + n):
                        break
                if do_point_pruning and desc0.shape[-2] > pruning_th:
                    keep0 = torch.where(model.get_pruning_mask(
                        token0, model.log_assignment[i].get_matchability(desc0), i))[1]
                    ind0, desc0 = ind0.index_select(0, keep0), desc0.index_select(1, keep0)
                    encoding0 = encoding0.index_select(-2, keep0)
                if do_point_pruning and desc1.shape[-2] > pruning_th:
                    keep1 = torch.where(model.get_pruning_mask(
                        token1, model.log_assignment[i].get_matchability(desc1), i))[1]
                    ind1, desc1 = ind1.index_select(0, keep1), desc1.index_select(1, keep1)
                    encoding1 = encoding1.index_select(-2, keep1)
            if desc0.shape[-2] == 0 or desc1.shape[-2] == 0:
                return matches0, scores0
            scores, _ = model.log_assignment[i](desc0, desc1)
            m0, _, mscores0, _ = filter_matches(scores, conf.filter_threshold)
            m0, mscores0 = m0[0].numpy(), mscores0[0].float().numpy()
            ind0, ind1 = ind0.numpy(), ind1.numpy()
        matches0[ind0] = np.where(m0 > -1, ind1[np.maximum(m0, 0)], -1)
        scores0[ind0] = mscores0
        return matches0, scores0


class LightGlueMatcher:
    def __init__(self, **options: Any):
        self.config = LightGlueConfig(**options)
        if self.config.features is not None and self.config.features not in PRESET_WEIGHTS:
            raise UnknownNameError("LightGlue weights", self.config.features, list(PRESET_WEIGHTS))
        workers = self.config.workers
        if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 1):
            raise ConfigError(f"lightglue: workers must be a whole number ≥ 1 (or null: automatic), not {workers!r}")
        self.preset = self.config.features
        self._model: Any = None
        self._runner: LightGlueRunner | None = None
        self._pool: Any = None

    @property
    def db_3d_only(self) -> bool:
        """Whether query ↔ database matching should get only the database keypoints with a 3-D point."""
        return bool(self.config.db_3d_only)

    def identity(self) -> dict[str, Any]:
        identity = {
            "name": "lightglue", "kornia": version("kornia"),
            **{k: v for k, v in asdict(self.config).items() if k not in ("weights", "workers", "db_3d_only")},
        }
        if self.config.db_3d_only:  # only then, so the caches of runs without it keep their keys
            identity["db_3d_only"] = True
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
            self.close()
            self.preset, self._model, self._runner = preset, None, None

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

    def runner(self) -> LightGlueRunner:
        if self._runner is None:
            self._runner = LightGlueRunner(self.model())
        return self._runner

    def match(
        self, pairs: list[tuple[LocalFeatures, LocalFeatures]]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        if self.preset is None:
            self.model()  # the error that says what to do
        work = [k for k, (f0, f1) in enumerate(pairs) if len(f0) and len(f1)]
        workers = self.workers()
        if workers > 1 and len(work) > 1 and (
                self.config.workers is not None or self._pool is not None or len(work) >= AUTO_MIN_PAIRS):
            pool = self.pool()
            futures = {k: pool.submit(_worker_match, *pairs[k]) for k in work}
            return [futures[k].result() if k in futures else _no_matches(pairs[k][0])
                    for k in range(len(pairs))]
        runner = self.runner()
        return [runner.match(f0, f1) for f0, f1 in pairs]

    def workers(self) -> int:
        """How many processes match a large enough batch (see LightGlueConfig.workers)."""
        if self.config.workers is not None:
            return self.config.workers
        from ..features.learned import configure_torch_threads

        requested = os.environ.get("NOCVL_THREADS") or os.environ.get("OMP_NUM_THREADS")
        per_worker = configure_torch_threads() if requested else 1
        return max(1, min(AUTO_MAX_WORKERS, usable_cores() // per_worker))

    def pool(self) -> Any:
        """``workers`` spawned processes (fork is unsafe after torch's OpenMP started), kept for
        the matcher's lifetime, each with its own model and prepared-image cache."""
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            workers = self.workers()
            threads = max(1, usable_cores() // workers)
            options = {**asdict(self.config), "workers": 1, "features": self.preset}
            self._pool = ProcessPoolExecutor(
                workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=_worker_start, initargs=(options, threads))
            weakref.finalize(self, self._pool.shutdown, wait=False, cancel_futures=True)
        return self._pool

    def close(self) -> None:
        """Stop the worker processes (a later match starts new ones)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


AUTO_MIN_PAIRS = 16  # workers=None: smaller calls run in this process (a worker takes seconds to start)
AUTO_MAX_WORKERS = 4  # workers=None: each worker holds its own torch, model and cache (~1.5 GB at 5000 keypoints)


def usable_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _no_matches(features: LocalFeatures) -> tuple[np.ndarray, np.ndarray]:
    return np.full(len(features), -1, np.int32), np.zeros(len(features), np.float32)


_WORKER: LightGlueRunner | None = None


def _worker_start(options: dict[str, Any], threads: int) -> None:
    os.environ["NOCVL_THREADS"] = os.environ["OMP_NUM_THREADS"] = str(threads)
    global _WORKER
    _WORKER = LightGlueMatcher(**options).runner()


def _worker_match(f0: LocalFeatures, f1: LocalFeatures) -> tuple[np.ndarray, np.ndarray]:
    assert _WORKER is not None
    return _WORKER.match(f0, f1)
