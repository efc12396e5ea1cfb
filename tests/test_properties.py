"""Property-based tests (hypothesis, derandomized): symmetries of the estimators and a frame
reader that fails only with the project's own errors.

* A scene rotated about the radar's z axis rotates Kellner's estimate with it (point-cloud level:
  the azimuths turn by the angle, the velocity turns with them; 2-D and 3-D models) and the
  Doppler fit shared by Kellner and modified DOA (``ransac_doppler_fit``, design rows rotated).
* Reversing time (negating every radial velocity, i.e. the velocity) negates the estimate.
* Scaling a raw cube by a positive factor leaves the yuan, kellner and modified-doa estimates
  as they were (validity, reason and velocity).
* Permuting the channels together with their element positions leaves them as they were
  (channel 0, the reference channel of the detection, stays first).
* ``load_frame`` on random byte corruption of a valid small frame file returns a frame or
  raises a :class:`~radar_odom.errors.RadarOdomError`, nothing else.

Small cubes (4 x 4 array, 32 chirps, 64 samples) keep each example in tens of milliseconds;
the whole file runs in well under a minute on one core.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from radar_odom import ArrayGeometry, Frame, RadarConfig, Scatterers, SimulationConfig, make_estimator, simulate_frame
from radar_odom.egomotion.kellner import RansacConfig, fit_point_cloud, ransac_doppler_fit
from radar_odom.egomotion.pointcloud import PointCloud
from radar_odom.egomotion.yuan import YuanConfig
from radar_odom.errors import EstimationError, RadarOdomError
from radar_odom.io import load_frame, save_frame
from radar_odom.motion import ConstantTwistMotion
from radar_odom.scene import amplitude_from_rcs

SMALL_RADAR = RadarConfig(n_samples=64, n_chirps=32, frame_period_s=1e-3)
ARRAY = ArrayGeometry.from_virtual(ArrayGeometry.ura(4, 4, radar=SMALL_RADAR).element_positions_m)


def _settings(n: int):
    return settings(
        max_examples=n,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )


def _rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# -- Doppler fits and point clouds --------------------------------------------------------


def _doppler_scene(seed: int, n_points: int, outlier_share: float):
    """Directions, a velocity and radial velocities v_r = -u . v (+ noise, + moving outliers)."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(-np.pi / 3, np.pi / 3, n_points)
    el = rng.uniform(-np.pi / 6, np.pi / 6, n_points)
    rng_m = rng.uniform(2.0, 40.0, n_points)
    v = np.array([rng.uniform(-3, 3), rng.uniform(5, 14), rng.uniform(-3, 3)])
    u = np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)], axis=1)
    vr = -u @ v + rng.normal(0.0, 0.02, n_points)
    movers = rng.random(n_points) < outlier_share
    vr[movers] += rng.uniform(1.0, 5.0, int(movers.sum())) * rng.choice([-1, 1], int(movers.sum()))
    return az, el, rng_m, u, v, vr


def _fit(design, vr, seed: int):
    """ransac_doppler_fit, or the message of the EstimationError it raises (no consensus)."""
    try:
        return ransac_doppler_fit(design, vr, 0.1, np.random.default_rng(seed), max_iterations=20)[0]
    except EstimationError as exc:
        return str(exc)


seeds = st.integers(min_value=0, max_value=2**32 - 1)
angles = st.floats(min_value=-np.pi / 18, max_value=np.pi / 18, allow_nan=False)  # +-10 deg about z


@_settings(300)
@given(seed=seeds, n_points=st.integers(8, 60), outlier_share=st.floats(0.0, 0.35), angle=angles)
def test_rotating_the_scene_about_z_rotates_the_doppler_fit(seed, n_points, outlier_share, angle):
    _, _, _, u, _, vr = _doppler_scene(seed, n_points, outlier_share)
    rot = _rot_z(angle)
    fit, fit_rot = _fit(u, vr, 1), _fit(u @ rot.T, vr, 1)
    if isinstance(fit, str):
        assert fit_rot == fit
        return
    np.testing.assert_array_equal(fit_rot.inliers, fit.inliers)
    np.testing.assert_allclose(fit_rot.x, rot @ fit.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fit_rot.covariance, rot @ fit.covariance @ rot.T, rtol=1e-6, atol=1e-12)


@_settings(200)
@given(seed=seeds, n_points=st.integers(8, 60), outlier_share=st.floats(0.0, 0.35), angle=angles,
       model=st.sampled_from(["3d", "2d"]))
def test_rotating_a_point_cloud_about_z_rotates_kellner_and_reversing_time_negates_it(
    seed, n_points, outlier_share, angle, model
):
    az, el, rng_m, _, _, vr = _doppler_scene(seed, n_points, outlier_share)
    if model == "2d":
        el = np.zeros_like(el)
    ransac = RansacConfig(inlier_threshold_mps=0.1, max_iterations=20)
    base = fit_point_cloud(PointCloud.from_arrays(rng_m, az, vr, el), model, ransac, 6, "kellner")
    turned = fit_point_cloud(PointCloud.from_arrays(rng_m, az + angle, vr, el), model, ransac, 6, "kellner")
    reversed_ = fit_point_cloud(PointCloud.from_arrays(rng_m, az, -vr, el), model, ransac, 6, "kellner")
    assert base.valid == turned.valid == reversed_.valid
    if not base.valid:
        assert turned.diagnostics["reason"] == base.diagnostics["reason"]
        return
    rot = _rot_z(angle)
    # Floats of the turned azimuths differ in the last bits: the fit moves by rounding only.
    np.testing.assert_allclose(turned.velocity_mps, rot @ base.velocity_mps, rtol=0, atol=1e-6)
    np.testing.assert_allclose(reversed_.velocity_mps, -base.velocity_mps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(reversed_.covariance, base.covariance, rtol=1e-9, atol=1e-15)


@_settings(100)
@given(seed=seeds, n_points=st.integers(8, 60), outlier_share=st.floats(0.0, 0.35))
def test_reversing_time_negates_the_doppler_fit(seed, n_points, outlier_share):
    _, _, _, u, _, vr = _doppler_scene(seed, n_points, outlier_share)
    fit, back = _fit(u, vr, 3), _fit(u, -vr, 3)
    if isinstance(fit, str):
        assert back == fit
        return
    np.testing.assert_array_equal(back.inliers, fit.inliers)
    np.testing.assert_allclose(back.x, -fit.x, rtol=0, atol=1e-12)


# -- raw frames ----------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _frame(scene: int) -> Frame:
    """A noisy small frame of 30 scatterers (cached: the properties transform it)."""
    rng = np.random.default_rng(1000 + scene)
    n = 30
    r = rng.uniform(3.0, 70.0, n)
    az = np.deg2rad(rng.uniform(-40, 40, n))
    el = np.deg2rad(rng.uniform(-20, 40, n))
    u = np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)], axis=1)
    v = np.array([rng.uniform(-3, 3), rng.uniform(5, 12), rng.uniform(-2, 2)])
    w = np.deg2rad(rng.uniform(-10, 10, 3))
    scat = Scatterers(u * r[:, None], amplitude_from_rcs(rng.uniform(0, 10, n), rng), np.zeros((n, 3)))
    return simulate_frame(
        scat, ConstantTwistMotion(v, w), SMALL_RADAR, ARRAY, config=SimulationConfig(snr_db=40.0), rng=scene
    )


_ESTIMATORS = {
    "yuan": lambda: make_estimator("yuan", group_length=16),
    "kellner": lambda: make_estimator("kellner"),
    "modified-doa": lambda: make_estimator("modified-doa", proposed=YuanConfig(group_length=16)),
}
N_SCENES = 6


@functools.lru_cache(maxsize=None)
def _reference(scene: int, method: str):
    return _ESTIMATORS[method]().process_frame(_frame(scene))


def test_the_frames_are_estimable():
    """The properties below compare estimates; most of the scenes must have one."""
    valid = {m: sum(_reference(s, m).valid for s in range(N_SCENES)) for m in _ESTIMATORS}
    assert valid["kellner"] == N_SCENES and valid["yuan"] >= N_SCENES // 2, valid


def _assert_same_estimate(result, ref, atol_mps: float) -> None:
    assert result.valid == ref.valid
    assert result.diagnostics.get("reason") == ref.diagnostics.get("reason")
    if ref.valid:
        np.testing.assert_allclose(result.velocity_mps, ref.velocity_mps, rtol=0, atol=atol_mps)
        np.testing.assert_allclose(result.angular_velocity_radps, ref.angular_velocity_radps, rtol=0, atol=1e3 * atol_mps)


methods = st.sampled_from(sorted(_ESTIMATORS))
scenes = st.integers(0, N_SCENES - 1)


@_settings(150)
@given(scene=scenes, method=methods, log_factor=st.floats(-30.0, 30.0, allow_nan=False))
def test_scaling_the_cube_changes_nothing(scene, method, log_factor):
    frame = _frame(scene)
    factor = np.float32(10.0**log_factor)  # 1e-30 to 1e30: the scaled samples stay normal float32
    scaled = Frame(frame.cube * factor, frame.radar, frame.array, frame.start_time_s)
    result = _ESTIMATORS[method]().process_frame(scaled)
    # The samples round to float32 after scaling: the estimate may move by rounding only.
    _assert_same_estimate(result, _reference(scene, method), 1e-4)


@_settings(150)
@given(scene=scenes, method=methods, order=st.permutations(list(range(1, ARRAY.n_virtual))))
def test_permuting_channels_with_their_positions_changes_nothing(scene, method, order):
    frame = _frame(scene)
    perm = np.array([0, *order])
    permuted = Frame(
        frame.cube[perm], frame.radar, ArrayGeometry.from_virtual(ARRAY.element_positions_m[perm]), frame.start_time_s
    )
    result = _ESTIMATORS[method]().process_frame(permuted)
    _assert_same_estimate(result, _reference(scene, method), 1e-4)


# -- the frame reader on damaged files ---------------------------------------------------


@pytest.fixture(scope="module")
def tiny_frame_bytes(tmp_path_factory) -> bytes:
    """A valid frame file of 4 channels x 8 chirps x 16 samples: mostly metadata."""
    radar = RadarConfig(n_samples=16, n_chirps=8, frame_period_s=1e-3)
    array = ArrayGeometry.from_virtual([[0, 0, 0], [0, 0.002, 0], [0, 0, 0.002], [0, 0.002, 0.002]])
    cube = (np.random.default_rng(5).standard_normal((4, 8, 16, 2)).astype(np.float32).view(np.complex64))[..., 0]
    from radar_odom.frame import Truth

    frame = Frame(cube, radar, array, 1.5, Truth([1.0, 2.0, 3.0], [0.1, 0.2, 0.3]))
    path = save_frame(tmp_path_factory.mktemp("tiny") / "tiny.h5", frame)
    load_frame(path)
    return path.read_bytes()


@_settings(400)
@given(data=st.data())
def test_load_frame_raises_only_project_errors_on_corruption(tmp_path, tiny_frame_bytes, data):
    raw = bytearray(tiny_frame_bytes)
    n_edits = data.draw(st.integers(1, 8), label="edits")
    for _ in range(n_edits):
        # Half of the edits hit the first 4 KiB: superblock, object headers, attributes.
        limit = data.draw(st.sampled_from([min(4096, len(raw)), len(raw)]), label="region")
        offset = data.draw(st.integers(0, limit - 1), label="offset")
        raw[offset] = data.draw(st.integers(0, 255), label="byte")
    if data.draw(st.booleans(), label="truncate"):
        raw = raw[: data.draw(st.integers(0, len(raw)), label="length")]
    path = tmp_path / "damaged.h5"
    path.write_bytes(bytes(raw))
    try:
        frame = load_frame(path)
    except RadarOdomError as exc:
        assert "damaged.h5" in str(exc)
    else:
        assert frame.cube.shape[0] == frame.array.n_virtual
        assert np.isfinite(frame.start_time_s)
