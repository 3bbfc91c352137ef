"""AnyLoc retriever: the released vocabulary layout, the demo's resize and crop, the value facet,
VLAD (hard and soft, as AnyLoc codes them) and GeM against independent loops, the one-line
errors, identity, and ``nocvl vpr`` end to end (ViT-S/14 on tiny images; same code as ViT-G)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from test_vpr import vpr_folder

from nocvl.checkpoints import CheckpointError, read_manifest
from nocvl.cli import main
from nocvl.config import stable_hash
from nocvl.devices import takes_device
from nocvl.errors import ConfigError, MissingFileError
from nocvl.retrieval import RETRIEVERS
from nocvl.retrieval.anyloc import AnyLocRetriever, anyloc, crop_to_patches, gem, vlad
from nocvl.retrieval.dinov2 import ARCHS

torch.set_num_threads(1)
SMALL = dict(backbone="vits14", layer=9, resize_max=56)


@pytest.fixture(autouse=True)
def empty_torch_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))
    return tmp_path / "torch-home" / "hub" / "checkpoints"


def test_released_vocabulary_layout_fits_vitg_layer31_value() -> None:
    manifest = read_manifest("anyloc_vocabulary")
    words, width = manifest["keys"]["c_centers"]
    assert (words, width) == (32, ARCHS["vitg14"].embed_dim)  # value facet: a third of qkv's 3·1536
    assert words * width == 49152 and "l31_value_c32" in manifest["published_at"]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Meta's layout with random weights, and an 8-word vocabulary in AnyLoc's format."""
    folder = tmp_path_factory.mktemp("anyloc")
    network = anyloc(random_init=True, seed=1, aggregation="gem", **SMALL).network
    torch.save(network.state_dict(), folder / "dinov2_vits14_pretrain.pth")
    torch.save(
        0.5 * F.normalize(torch.randn(8, 384, generator=torch.Generator().manual_seed(2))), folder / "c.pt"
    )
    return {"weights": folder / "dinov2_vits14_pretrain.pth", "vocabulary": folder / "c.pt"}


def retriever(files: dict[str, Path], **options) -> AnyLocRetriever:
    defaults = {"weights": str(files["weights"]), "vocabulary": str(files["vocabulary"]), **SMALL}
    if options.get("aggregation") == "gem":
        defaults.pop("vocabulary")
    return anyloc(**{**defaults, **options})


def images(seed: int = 0, sizes=((40, 70), (40, 70), (90, 30))) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for h, w in sizes]


def test_resize_and_centre_crop_follow_the_demo(files: dict[str, Path]) -> None:
    model = retriever(files, resize_max=112)
    assert model.to_input(images(sizes=((150, 100),))[0]).shape == (3, 112, 70)  # 112 × int(74.6) → crop
    assert model.to_input(images(sizes=((90, 160),))[0]).shape == (3, 56, 112)  # int(63) × 112 → crop
    assert model.to_input(images(sizes=((45, 60),))[0]).shape == (3, 42, 56)  # below the limit: crop only
    x = torch.arange(17 * 15, dtype=torch.float32).reshape(1, 17, 15)
    cropped = crop_to_patches(x)  # offsets round(3/2)=2 and round(1/2)=0, as Python's round
    assert cropped.shape == (1, 14, 14) and cropped[0, 0, 0] == x[0, 2, 0]
    with pytest.raises(ConfigError, match="smaller than one 14-pixel patch"):
        crop_to_patches(torch.zeros(3, 13, 40))


def test_value_facet_is_the_last_third_of_qkv_of_the_block(files: dict[str, Path]) -> None:
    model = retriever(files, aggregation="gem")
    x = model.to_input(images()[0])[None]
    with torch.inference_mode():
        tokens = model.network.prepare_tokens(x)
        for block in model.network.blocks[:9]:
            tokens = block(tokens)
        qkv = model.network.blocks[9].attn.qkv(model.network.blocks[9].norm1(tokens))  # type: ignore[operator,union-attr]
        expected = F.normalize(qkv[:, 1:, 768:], dim=-1)
        np.testing.assert_allclose(model.features(x).numpy(), expected.numpy(), atol=1e-5)
        key = retriever(files, aggregation="gem", facet="key").features(x)
    np.testing.assert_allclose(key.numpy(), F.normalize(qkv[:, 1:, 384:768], dim=-1).numpy(), atol=1e-5)


def their_vlad(x: np.ndarray, centres: np.ndarray, soft: bool) -> np.ndarray:
    """AnyLoc's VLAD.generate as a loop: residuals [q, c, d] to every centre; hard: word k sums
    the residuals to c_k of the descriptors labelled k; soft: w_qk times all of q's residuals."""
    residuals = x[:, None, :] - centres[None, :, :]
    cosine = (x / np.linalg.norm(x, axis=1, keepdims=True)) @ (
        centres / np.linalg.norm(centres, axis=1, keepdims=True)
    ).T
    words = np.zeros_like(centres)
    for k in range(len(centres)):
        if soft:
            weights = np.exp(cosine) / np.exp(cosine).sum(1, keepdims=True)
            total = (weights[:, k, None, None] * residuals).reshape(-1, x.shape[1]).sum(0)
        else:
            total = residuals[cosine.argmax(1) == k, k].sum(0)
        norm = np.linalg.norm(total)
        words[k] = total / norm if norm > 0 else 0
    flat = words.reshape(-1)
    return flat / np.linalg.norm(flat)


@pytest.mark.parametrize("soft", [False, True])
def test_vlad_is_anylocs(soft: bool) -> None:
    generator = torch.Generator().manual_seed(0)
    x = F.normalize(torch.randn(2, 30, 16, generator=generator), dim=-1)
    centres = 0.7 * torch.randn(5, 16, generator=generator)
    ours = vlad(x, centres, 1.0 if soft else None).numpy()
    for b in range(2):
        np.testing.assert_allclose(ours[b], their_vlad(x[b].numpy(), centres.numpy(), soft), atol=1e-5)
    assert ours.shape == (2, 80)


def test_gem_is_the_signed_root_of_the_mean_power() -> None:
    x = torch.randn(2, 20, 8, generator=torch.Generator().manual_seed(1))
    mean = (x.numpy() ** 3).mean(axis=1)
    expected = np.cbrt(mean)
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(gem(x, 3.0).numpy(), expected, atol=1e-6)


def test_describe_batches_sizes_and_is_unit_norm(files: dict[str, Path]) -> None:
    model = retriever(files, batch_size=2)
    batch = images()
    together = model.describe(batch)
    assert together.shape == (3, 8 * 384) and model.dim == 3072 and together.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(together, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(together, np.concatenate([model.describe([i]) for i in batch]), atol=1e-5)
    with torch.inference_mode():
        features = model.features(model.to_input(batch[2])[None])
        np.testing.assert_allclose(together[2], vlad(features, model.centres, None)[0].numpy(), atol=1e-6)  # type: ignore[arg-type]
    gem_model = retriever(files, aggregation="gem")
    assert gem_model.describe(batch).shape == (3, 384) and gem_model.dim == 384


def test_wrong_files_and_options_are_one_line_errors(files: dict[str, Path], tmp_path: Path) -> None:
    narrow = tmp_path / "narrow.pt"
    torch.save(torch.zeros(8, 100), narrow)
    with pytest.raises(
        CheckpointError, match=r"narrow\.pt holds shape \(8, 100\), expected a \(K, 384\) tensor"
    ):
        retriever(files, vocabulary=str(narrow))
    as_dict = tmp_path / "dict.pt"
    torch.save({"c_centers": torch.zeros(8, 384)}, as_dict)
    with pytest.raises(CheckpointError, match=r"dict\.pt holds dict, expected .*c_centers\.pt"):
        retriever(files, vocabulary=str(as_dict))
    with pytest.raises(MissingFileError, match=r"absent\.pt.*l31_value_c32"):
        retriever(files, vocabulary=str(tmp_path / "absent.pt"))
    with pytest.raises(CheckpointError, match="looks like DINOv2 vits14"):
        retriever(files, backbone="vitb14", layer=9)
    with pytest.raises(
        MissingFileError, match=r"dl\.fbaipublicfiles\.com/dinov2/dinov2_vitg14/dinov2_vitg14_pretrain\.pth"
    ):
        anyloc(vocabulary=str(files["vocabulary"]))
    for options, message in (
        ({"aggregation": "vlad"}, "needs vocabulary=c_centers.pt"),
        ({"aggregation": "gem", "vocabulary": "c.pt"}, "gem uses no vocabulary"),
        ({"aggregation": "gem", "layer": 12}, r"layer 12 is not a block of vits14 \(0 … 11\)"),
        ({"aggregation": "gem", "facet": "attn"}, "facet must be one of query, key, value, token"),
        ({"aggregation": "gem", "gem_p": 2.5}, "gem_p 2.5 must be a whole number"),
        ({"aggregation": "gem", "weights": "w.pth"}, "either weights=PATH or random_init=true"),
        (
            {"aggregation": "gem", "layers": 3},
            r"--retrieval-opt of anyloc: unknown option\(s\) layers; valid: vocabulary ",
        ),
    ):
        with pytest.raises(ConfigError, match=message):
            anyloc(random_init=True, **{**SMALL, **options})


def test_identity_follows_weights_vocabulary_and_aggregation(files: dict[str, Path], tmp_path: Path) -> None:
    other = tmp_path / "other.pt"
    torch.save(torch.randn(8, 384), other)
    copy = tmp_path / "copy.pt"
    shutil.copyfile(files["vocabulary"], copy)

    def key(**options) -> str:
        return stable_hash(retriever(files, **options).identity())

    assert key() == key(vocabulary=str(copy)) != key(vocabulary=str(other))
    assert len({key(), key(assignment="soft"), key(aggregation="gem"), key(resize_max=112)}) == 4
    identity = retriever(files).identity()
    assert (
        identity["name"] == "anyloc" and identity["words"] == 8 and len(identity["vocabulary_sha256"]) == 64
    )
    assert RETRIEVERS.load("anyloc") is anyloc and takes_device(anyloc)


def test_nocvl_vpr_runs_anyloc(files: dict[str, Path], tmp_path: Path, capsys) -> None:
    folder = tmp_path / "my_vpr"
    vpr_folder(folder, "queries_night")
    options = [
        f"backbone={SMALL['backbone']}",
        f"layer={SMALL['layer']}",
        f"vocabulary={files['vocabulary']}",
    ]
    code = main(
        [
            "vpr", "--dataset", str(folder), "--retrieval", "anyloc", "--weights", str(files["weights"]),
            *[item for option in options for item in ("--retrieval-opt", option)],
            "--out", str(tmp_path / "out"), "--data-root", str(tmp_path), "--device", "cpu",
        ]
    )  # fmt: skip
    assert code == 0 and "R@1" in capsys.readouterr().out
    metrics = json.loads(next((tmp_path / "out").rglob("metrics.json")).read_text())
    assert metrics["components"]["retrieval"]["name"] == "anyloc"
    assert metrics["components"]["retrieval"]["dim"] == 3072
