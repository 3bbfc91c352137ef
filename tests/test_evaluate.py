import numpy as np
import pytest

from nocvl.evaluate import THRESHOLDS, pose_errors, recall_at, retrieval_positives, success_rates
from nocvl.io.text import Pose


def rotation_z(degrees):
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_pose_errors_hand_computed():
    truth = Pose(np.eye(3), np.array([0.0, 0.0, 0.0]))
    # Rotated by 3° about z, camera centre moved to (0.3, 0.4, 0): t = -R c.
    R = rotation_z(3.0)
    estimate = Pose(R, -R @ np.array([0.3, 0.4, 0.0]))
    position, rotation = pose_errors(estimate, truth)
    assert position == pytest.approx(0.5)
    assert rotation == pytest.approx(3.0)


def test_thresholds_are_inclusive_and_need_both_conditions():
    errors = [(0.25, 2.0), (0.2, 2.5), (0.5, 5.0), (4.9, 10.1), None]
    # (0.25,2): only the first; (0.5,5): first three; (5,10): first three (the 4th fails on rotation).
    assert success_rates(errors) == pytest.approx([20.0, 60.0, 60.0])
    assert THRESHOLDS == ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def test_recall_at_n_with_25m_radius():
    centers = {"a": np.array([0.0, 0, 0]), "b": np.array([25.0, 0, 0]), "c": np.array([60.0, 0, 0])}
    far_first = retrieval_positives(np.array([50.0, 0, 0]), ["a", "b", "c"], centers)
    assert far_first == [False, True, True]  # b is exactly 25 m away: inclusive
    rows = [far_first, [False, False, False], [True, False, False]]
    assert recall_at(rows, [1, 2, 3]) == pytest.approx({"1": 100 / 3, "2": 200 / 3, "3": 200 / 3})
