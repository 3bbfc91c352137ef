"""SIFT extraction and mutual NN: the vectorised code against plain per-item definitions,
and one-line option errors."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from nocvl.errors import ConfigError
from nocvl.features.base import to_original_pixels
from nocvl.features.sift import ColmapSiftExtractor, SiftExtractor, root_sift
from nocvl.matching.mnn import MutualNNMatcher, mutual_nn_match


def textured_image(height: int = 240, width: int = 320, seed: int = 0) -> np.ndarray:
    """Blurred noise at two scales plus a few discs: corners and blobs for SIFT."""
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.random((height // 8, width // 8), np.float32), (width, height))
    fine = cv2.GaussianBlur(rng.random((height, width), np.float32), (0, 0), 1.5)
    image = 0.6 * coarse + 0.4 * fine
    for _ in range(12):
        center = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        cv2.circle(image, center, int(rng.integers(3, 15)), float(rng.random()), -1)
    return np.clip(image * 255, 0, 255).astype(np.uint8)


def reference_extract(image: np.ndarray, max_keypoints: int) -> dict[str, np.ndarray]:
    """The definition, keypoint by keypoint: strongest first, RootSIFT, scale 1."""
    sift = cv2.SIFT_create(
        nfeatures=max_keypoints, nOctaveLayers=3, contrastThreshold=0.02, edgeThreshold=10.0
    )
    keypoints, descriptors = sift.detectAndCompute(image, None)
    order = sorted(range(len(keypoints)), key=lambda i: -np.float32(keypoints[i].response))[:max_keypoints]
    rows = []
    for i in order:
        d = descriptors[i].astype(np.float32)
        rows.append(np.sqrt(np.maximum(d / (np.abs(d).sum() + np.float32(1e-8)), 0)))
    return {
        "xy": np.array([keypoints[i].pt for i in order], np.float32),
        "descriptors": np.array(rows),
        "scores": np.array([keypoints[i].response for i in order], np.float32),
        "scales": np.array([keypoints[i].size for i in order], np.float32),
        "oris": np.deg2rad(np.array([keypoints[i].angle for i in order], np.float32)),
    }


def test_sift_equals_the_per_keypoint_definition():
    image = textured_image()
    expected = reference_extract(image, max_keypoints=300)
    (features,) = SiftExtractor(max_keypoints=300).extract([image])
    assert 100 < len(features) <= 300
    np.testing.assert_array_equal(features.keypoints, to_original_pixels(expected["xy"], 1.0))
    np.testing.assert_array_equal(features.descriptors, expected["descriptors"])
    np.testing.assert_array_equal(features.scores, expected["scores"])
    np.testing.assert_array_equal(features.extras["scales"], expected["scales"])
    np.testing.assert_array_equal(features.extras["oris"], expected["oris"])
    assert features.descriptors.dtype == np.float32 and features.descriptors.flags.c_contiguous
    np.testing.assert_allclose(np.linalg.norm(features.descriptors, axis=1), 1, atol=1e-5)


def test_sift_on_a_downscaled_image_maps_back_to_original_pixels():
    image = textured_image(480, 640)
    (full,) = SiftExtractor(resize_max=None, max_keypoints=200).extract([image])
    (small,) = SiftExtractor(resize_max=320, max_keypoints=200).extract([image])
    assert small.image_size == full.image_size == (640, 480)
    assert small.keypoints.max(axis=0)[0] > 400  # in the 640-px frame, not the 320-px one
    assert np.median(small.extras["scales"]) > np.median(full.extras["scales"])


def test_root_sift_is_the_hellinger_map():
    rng = np.random.default_rng(1)
    descriptors = rng.integers(0, 200, (50, 128)).astype(np.float32)
    mapped = root_sift(descriptors)
    l1 = descriptors / descriptors.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(mapped @ mapped.T, np.sqrt(l1[:, None, :] * l1[None]).sum(-1), rtol=1e-5)
    assert mapped is not descriptors and descriptors.max() >= 1  # the input is left alone


def test_sift_of_a_blank_image_is_empty():
    (features,) = SiftExtractor().extract([np.full((64, 64), 128, np.uint8)])
    assert len(features) == 0 and features.descriptors.shape == (0, 128)


@pytest.mark.parametrize(
    "option, value, said",
    [
        ("max_keypoints", "abc", "--feature-opt of sift: max_keypoints='abc' is not an integer; valid: "),
        ("max_keypoints", -5, "sift: max_keypoints must be"),
        ("max_keypoints", 0, "sift: max_keypoints must be"),
        ("max_keypoints", 2.5, "--feature-opt of sift: max_keypoints=2.5 is not an integer; valid: "),
        ("max_keypoints", True, "--feature-opt of sift: max_keypoints=True is not an integer; valid: "),
        ("resize_max", 0, "sift: resize_max must be"),
        ("contrast_threshold", -0.1, "sift: contrast_threshold must be"),
        ("edge_threshold", 0.5, "sift: edge_threshold must be"),
        ("n_octave_layers", 0, "sift: n_octave_layers must be"),
        ("root", "yes", "--feature-opt of sift: root='yes' is not true or false; valid: "),
        ("n_octaves", 4, "--feature-opt of sift: unknown option(s) n_octaves; valid: max_keypoints "),
    ],
)
def test_sift_rejects_bad_options_in_one_line(option, value, said):
    with pytest.raises(ConfigError, match=re.escape(said)) as error:
        SiftExtractor(**{option: value})
    assert "\n" not in str(error.value)


def test_sift_accepts_valid_options():
    extractor = SiftExtractor(max_keypoints=1, resize_max=None, contrast_threshold=0, edge_threshold=1)
    assert extractor.identity()["max_keypoints"] == 1


def blob_image(center: tuple[float, float], size: tuple[int, int] = (96, 128)) -> np.ndarray:
    """One bright Gaussian blob at ``center`` (x, y; nocvl's convention, pixel centres at
    integers) on a dark background: the strongest DoG extremum sits at its centre."""
    ys, xs = np.mgrid[: size[0], : size[1]].astype(np.float32)
    blob = np.exp(-((xs - center[0]) ** 2 + (ys - center[1]) ** 2) / (2 * 4.0**2))
    return np.clip(30 + 200 * blob, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("extractor, tolerance", [(SiftExtractor, 0.4), (ColmapSiftExtractor, 0.02)])
def test_both_sifts_put_a_blob_at_its_centre_in_nocvl_pixels(extractor, tolerance):
    """COLMAP's pixel convention (top-left corner at 0) is moved to nocvl's. OpenCV's SIFT
    lands ~0.23 px right of and below the centre (its upsampled first octave maps x to 2x,
    not 2x + 0.5); kept as it is, since changing it would change every cached result."""
    center = (60.0, 41.0)
    (features,) = extractor(resize_max=None).extract([blob_image(center)])
    nearest = np.linalg.norm(features.keypoints - np.float32(center), axis=1).min()
    assert nearest < tolerance


def test_sift_colmap_gives_unit_rootsift_rows_in_original_pixels():
    image = textured_image(480, 640)
    (full,) = ColmapSiftExtractor(resize_max=None, max_keypoints=400).extract([image])
    assert 50 < len(full) <= 400 and full.descriptors.shape == (len(full), 128)
    assert (np.diff(full.scores) <= 0).all()  # the coarsest kept, first
    (full,) = ColmapSiftExtractor(resize_max=None, max_keypoints=8192).extract([image])
    (small,) = ColmapSiftExtractor(resize_max=320, max_keypoints=8192).extract([image])
    assert full.descriptors.dtype == np.float32 and (full.descriptors >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(full.descriptors, axis=1), 1, atol=1e-5)
    assert small.image_size == full.image_size == (640, 480)
    assert small.keypoints.max(axis=0)[0] > 400  # in the 640-px frame, not the 320-px one
    assert np.median(small.extras["scales"]) > np.median(full.extras["scales"])
    (again,) = ColmapSiftExtractor(resize_max=None, max_keypoints=8192).extract([image])
    np.testing.assert_array_equal(again.keypoints, full.keypoints)  # deterministic
    np.testing.assert_array_equal(again.descriptors, full.descriptors)


def test_sift_colmap_first_octave_0_keeps_fewer_keypoints_than_the_upsampled_one():
    image = textured_image(480, 640)
    (base,) = ColmapSiftExtractor(max_keypoints=8192).extract([image])
    (upsampled,) = ColmapSiftExtractor(max_keypoints=8192, first_octave=-1).extract([image])
    assert len(upsampled) > len(base) > 0
    (empty,) = ColmapSiftExtractor().extract([np.full((64, 64), 128, np.uint8)])
    assert len(empty) == 0 and empty.descriptors.shape == (0, 128)


@pytest.mark.parametrize(
    "option, value, said",
    [
        ("max_keypoints", 0, "sift-colmap: max_keypoints must be"),
        ("peak_threshold", -1, "sift-colmap: peak_threshold must be"),
        ("first_octave", -2, "sift-colmap: first_octave must be"),
        ("edge_threshold", 0.5, "sift-colmap: edge_threshold must be"),
        ("root", 1, "--feature-opt of sift-colmap: root=1 is not true or false; valid: "),
    ],
)
def test_sift_colmap_rejects_bad_options_in_one_line(option, value, said):
    with pytest.raises(ConfigError, match=re.escape(said)) as error:
        ColmapSiftExtractor(**{option: value})
    assert "\n" not in str(error.value)


def reference_mutual_nn(
    desc0: np.ndarray, desc1: np.ndarray, ratio: float | None, max_distance: float | None
) -> np.ndarray:
    """Row by row, in float64: the mutual nearest neighbour passing both tests, or -1."""
    similarity = desc0.astype(np.float64) @ desc1.astype(np.float64).T
    matches = np.full(len(desc0), -1)
    for i, row in enumerate(similarity):
        best, second = np.argsort(-row)[:2]
        d_best, d_second = np.sqrt(max(2 - 2 * row[best], 0)), np.sqrt(max(2 - 2 * row[second], 0))
        if similarity[:, best].argmax() != i:
            continue
        if ratio is not None and d_best > ratio * d_second:
            continue
        if max_distance is not None and d_best > max_distance:
            continue
        matches[i] = best
    return matches


@pytest.mark.parametrize("ratio, max_distance", [(None, None), (0.9, None), (0.8, 0.7)])
def test_mutual_nn_equals_the_row_by_row_definition(ratio, max_distance):
    rng = np.random.default_rng(2)
    desc1 = rng.random((300, 32), dtype=np.float32) ** 2
    desc0 = np.concatenate(
        [
            desc1[:150] + 0.05 * rng.random((150, 32), dtype=np.float32),
            rng.random((100, 32), dtype=np.float32) ** 2,
        ]
    )
    desc0, desc1 = (d / np.linalg.norm(d, axis=1, keepdims=True) for d in (desc0, desc1))
    matches, scores = mutual_nn_match(desc0, desc1, ratio, max_distance)
    expected = reference_mutual_nn(desc0, desc1, ratio, max_distance)
    np.testing.assert_array_equal(matches, expected)
    assert 20 < (matches > -1).sum() < 250
    valid = matches > -1
    np.testing.assert_allclose(scores[valid], (desc0[valid] * desc1[matches[valid]]).sum(1), rtol=1e-5)
    assert (scores[~valid] == 0).all() and matches.dtype == np.int32


@pytest.mark.parametrize("max_distance", [None, 0.5])
def test_mutual_nn_with_many_tied_maxima_keeps_argmax_first_row_rule(max_distance):
    """Coarsely quantised descriptors: many rows reach a column's maximum; the first wins."""
    rng = np.random.default_rng(3)
    desc1 = np.round(rng.random((60, 4), dtype=np.float32) * 2) + 0.5
    desc0 = np.concatenate([desc1[:40], desc1[10:30]])  # duplicated rows: exact ties
    desc0, desc1 = (d / np.linalg.norm(d, axis=1, keepdims=True) for d in (desc0, desc1))
    matches, _ = mutual_nn_match(desc0, desc1, None, max_distance)
    np.testing.assert_array_equal(matches, reference_mutual_nn(desc0, desc1, None, max_distance))
    assert (matches[40:] == -1).all()  # each duplicate comes after its first copy


def test_mutual_nn_with_empty_or_single_descriptor_sets():
    one, none = np.ones((1, 8), np.float32) / np.sqrt(8), np.zeros((0, 8), np.float32)
    assert mutual_nn_match(none, one, 0.9, None)[0].shape == (0,)
    assert (mutual_nn_match(one, none, 0.9, None)[0] == -1).all()
    assert mutual_nn_match(one, one, 0.9, None)[0].tolist() == [0]  # no second neighbour: no ratio test


@pytest.mark.parametrize(
    "option, value, said",
    [
        ("ratio", 0, "mnn: ratio must be a number in"),
        ("ratio", 1.5, "mnn: ratio must be a number in"),
        ("ratio", "abc", "--matcher-opt of mnn: ratio='abc' is not a number or null; valid: ratio "),
        ("ratio", True, "--matcher-opt of mnn: ratio=True is not a number or null; valid: ratio "),
        ("max_distance", -1, "mnn: max_distance must be a number in"),
        ("max_distance", 3, "mnn: max_distance must be a number in"),
    ],
)
def test_mnn_rejects_bad_options_in_one_line(option, value, said):
    with pytest.raises(ConfigError, match=re.escape(said)) as error:
        MutualNNMatcher(**{option: value})
    assert "\n" not in str(error.value)


def test_mnn_accepts_null_to_switch_a_test_off():
    assert MutualNNMatcher(ratio=None, max_distance=2).identity() == {
        "name": "mnn",
        "ratio": None,
        "max_distance": 2,
    }
