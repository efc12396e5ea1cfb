"""APE / RTE (Eq. 32, 33) against values worked out by hand; evo's pose metrics on known pairs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radar_odom.egomotion.base import EgoMotion
from radar_odom.errors import DataFormatError
from radar_odom.fusion.trajectory import Trajectory
from radar_odom.metrics import ape, evo_ape, evo_rpe, rte, velocity_ape
from radar_odom.motion import se3_exp


def _line(steps: list[float]) -> np.ndarray:
    """Positions along x after the given step lengths, starting at the origin."""
    x = np.concatenate([[0.0], np.cumsum(steps)])
    return np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])


def _trajectory(positions: np.ndarray, yaw: np.ndarray | None = None) -> Trajectory:
    n = positions.shape[0]
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = positions
    if yaw is not None:
        c, s = np.cos(yaw), np.sin(yaw)
        poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    return Trajectory(0.1 * np.arange(n), poses)


def test_ape_by_hand():
    # errors 1, 2, 3 -> sqrt(14 / 3); the second column errors 0, 0, 3 -> sqrt(3)
    est = np.array([[1.0, 5.0], [2.0, 5.0], [3.0, 8.0]])
    truth = np.array([[0.0, 5.0], [0.0, 5.0], [0.0, 5.0]])
    np.testing.assert_allclose(ape(est, truth), [math.sqrt(14 / 3), math.sqrt(3)], rtol=1e-12)
    # a row with a NaN (an invalid frame) leaves every column
    est_nan = np.vstack([est, [np.nan, 100.0]])
    np.testing.assert_allclose(ape(est_nan, np.vstack([truth, [0.0, 0.0]])), ape(est, truth), rtol=1e-12)
    assert np.all(np.isnan(ape([np.nan, np.nan], [0.0, 1.0])))


def test_ape_errors_name_the_shapes():
    with pytest.raises(DataFormatError, match=r"expected truth of shape \(3, 1\), got \(2, 1\)"):
        ape([1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(DataFormatError, match="finite"):
        ape([1.0], [np.nan])


def test_velocity_ape_skips_invalid_frames():
    truth = np.zeros((3, 6))
    good = EgoMotion(0.0, [0.1, 0.0, 0.0], [0.0, 0.0, 0.2], np.eye(6), 10, True)
    good2 = EgoMotion(1.0, [-0.3, 0.0, 0.0], [0.0, 0.0, 0.0], np.eye(6), 10, True)
    bad = EgoMotion.invalid(2.0, 0, "no detections")
    result = velocity_ape([good, good2, bad], truth)
    assert (result.n_valid, result.n_frames) == (2, 3)
    assert result["vx"] == pytest.approx(math.sqrt((0.01 + 0.09) / 2))
    assert result["wz"] == pytest.approx(math.sqrt(0.04 / 2))
    assert result["vy"] == 0.0


def test_rte_by_hand():
    truth = _line([1.0, 1.0, 1.0])
    est = _line([1.0, 1.5, 0.5])  # distances over 1 frame: 1, 1.5, 0.5 against 1, 1, 1
    assert rte(est, truth, 1) == pytest.approx(math.sqrt((0 + 0.25 + 0.25) / 3))
    assert rte(est, truth, 2) == pytest.approx(math.sqrt((0.25 + 0.0) / 2))  # 2.5 and 2 against 2
    assert rte(est, truth, 3) == pytest.approx(0.0)
    assert rte(est, truth, 4) is None  # no window fits in 4 poses


def test_rte_uses_distances_not_directions():
    # Eq. 33 compares lengths: a trajectory rotated about the origin has zero RTE
    truth = _line([1.0, 2.0, 0.5])
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert rte(truth @ rot.T, truth, 1) == pytest.approx(0.0, abs=1e-12)


def test_rte_rejects_bad_windows():
    with pytest.raises(DataFormatError, match="at least 1 frame"):
        rte(_line([1.0]), _line([1.0]), 0)
    with pytest.raises(DataFormatError, match="equal shape"):
        rte(_line([1.0]), _line([1.0, 1.0]), 1)


def test_evo_ape_aligned_removes_a_rigid_offset():
    rng = np.random.default_rng(7)
    truth_pos = np.cumsum(rng.normal(size=(50, 3)), axis=0)
    truth = _trajectory(truth_pos, yaw=np.linspace(0, 1, 50))
    offset = se3_exp(np.array([1.0, 2.0, 2.0, 0.0, 0.0, 0.0]))  # pure translation of length 3
    moved = Trajectory(truth.times_s, offset @ truth.poses)
    assert evo_ape(moved, truth, align=False) == pytest.approx(3.0, rel=1e-9)
    assert evo_ape(moved, truth, align=True) == pytest.approx(0.0, abs=1e-9)
    # the inputs are not modified by evo's in-place alignment
    np.testing.assert_array_equal(moved.poses, offset @ truth.poses)


def test_evo_ape_rotation_relation():
    truth = _trajectory(_line([1.0] * 9), yaw=np.zeros(10))
    est = _trajectory(_line([1.0] * 9), yaw=np.full(10, 0.05))
    assert evo_ape(est, truth, align=False, relation="rotation") == pytest.approx(0.05, rel=1e-9)


def test_evo_rpe_on_a_scaled_line():
    truth = _trajectory(_line([1.0] * 20))
    est = _trajectory(_line([1.1] * 20))  # every step 0.1 m too long
    assert evo_rpe(est, truth, delta_frames=1) == pytest.approx(0.1, rel=1e-9)
    assert evo_rpe(est, truth, delta_frames=5) == pytest.approx(0.5, rel=1e-9)
    assert math.isnan(evo_rpe(est, truth, delta_frames=25))


def test_evo_metrics_need_the_truth_at_the_same_times():
    truth = _trajectory(_line([1.0] * 5))
    shifted = Trajectory(truth.times_s + 0.05, truth.poses)
    with pytest.raises(DataFormatError, match="same|times"):
        evo_ape(shifted, truth)
    with pytest.raises(DataFormatError, match="delta_frames"):
        evo_rpe(truth, truth, delta_frames=0)


def test_evo_ape_alignment_of_a_straight_line_is_refused_clearly():
    truth = _trajectory(_line([1.0] * 9))
    with pytest.raises(DataFormatError, match="collinear"):
        evo_ape(truth, truth, align=True)
    assert evo_ape(truth, truth, align=False) == pytest.approx(0.0)
