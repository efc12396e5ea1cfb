"""Translation stage against Eq. 25-27 and exact path geometry: ambiguity, directions, search."""

import numpy as np
import pytest

from radar_odom import ArrayGeometry, ConstantTwistMotion, RadarConfig
from radar_odom.dsp.range_doppler import effective_carrier_hz
from radar_odom.egomotion.translation import (
    ambiguity_period_mps,
    combined_phase_difference,
    effective_directions,
    pattern_search_velocity,
    resolve_ambiguity,
    rotation_phase_term_mps,
)
from radar_odom.radar import SPEED_OF_LIGHT_MPS
from radar_odom.scene import directions

RADAR = RadarConfig()  # Table I: lambda = 3.89 mm, T = 20 us
TRUE_V = np.array([8.0, -1.5, 0.6])


def _wrapped_phase(u_dot_v, radar, separation, wavelength_m=None):
    """Eq. 26, ``4 pi T du (u . v) / lambda``, wrapped to (-pi, pi]."""
    lam = radar.wavelength_m if wavelength_m is None else wavelength_m
    phase = 4 * np.pi * radar.pri_s * separation * u_dot_v / lam
    return np.angle(np.exp(1j * phase))


def _unit(rng, k):
    return directions(rng.uniform(-1.0, 1.0, k), rng.uniform(-0.6, 0.6, k))


@pytest.mark.parametrize("separation", [1, 16, 64, 192])
def test_ambiguity_period(separation):
    period = ambiguity_period_mps(RADAR, separation)
    assert period == pytest.approx(RADAR.wavelength_m / (2 * RADAR.pri_s * separation), rel=1e-12)
    # The same as the velocity bin of a DFT over `separation` chirps; twice the unambiguous
    # radial velocity for adjacent chirps.
    assert period == pytest.approx(RADAR.velocity_resolution_mps(separation), rel=1e-12)
    if separation == 1:
        assert period == pytest.approx(2 * RADAR.max_radial_velocity_mps, rel=1e-12)
    lam = np.array([3.8e-3, 3.9e-3, 4.0e-3])
    np.testing.assert_allclose(
        ambiguity_period_mps(RADAR, separation, lam), lam / (2 * RADAR.pri_s * separation)
    )


@pytest.mark.parametrize("separation", [16, 64, 192])
def test_resolve_ambiguity_exact_within_half_a_period(rng, separation):
    truth = rng.uniform(-15.0, 15.0, 500)
    period = ambiguity_period_mps(RADAR, separation)
    coarse = truth + rng.uniform(-0.45, 0.45, truth.size) * period
    resolved = resolve_ambiguity(_wrapped_phase(truth, RADAR, separation), coarse, RADAR, separation)
    np.testing.assert_allclose(resolved, truth, rtol=0, atol=1e-9)


@pytest.mark.parametrize("separation", [16, 192])
def test_resolve_ambiguity_beyond_half_a_period_is_off_by_one_period(rng, separation):
    # The limit: the coarse value picks the cycle, so a coarse error e with 0.5 < |e| < 1.5
    # periods lands on the neighbouring cycle, exactly one period off in the direction of e.
    truth = rng.uniform(-15.0, 15.0, 500)
    period = ambiguity_period_mps(RADAR, separation)
    error = rng.choice([-1.0, 1.0], truth.size) * rng.uniform(0.55, 1.45, truth.size) * period
    resolved = resolve_ambiguity(_wrapped_phase(truth, RADAR, separation), truth + error, RADAR, separation)
    np.testing.assert_allclose(resolved - truth, np.sign(error) * period, rtol=0, atol=1e-9)


def test_resolve_ambiguity_honours_per_cell_wavelengths(rng):
    separation = 192
    truth = rng.uniform(-15.0, 15.0, 200)
    ranges = rng.uniform(2.0, 60.0, truth.size)
    lam = SPEED_OF_LIGHT_MPS / effective_carrier_hz(RADAR, ranges)  # the cells' effective wavelengths
    phase = _wrapped_phase(truth, RADAR, separation, lam)
    coarse = truth + rng.uniform(-0.4, 0.4, truth.size) * ambiguity_period_mps(RADAR, separation)
    resolved = resolve_ambiguity(phase, coarse, RADAR, separation, lam)
    np.testing.assert_allclose(resolved, truth, rtol=0, atol=1e-9)
    # The centre wavelength instead scales u . v by lambda_c / lambda_k: ~1e-4, 1.5 mm/s at 15 m/s.
    centre = resolve_ambiguity(phase, coarse, RADAR, separation)
    np.testing.assert_allclose(centre, truth * RADAR.wavelength_m / lam, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(centre - truth)) > 1e-3


def test_combined_phase_difference_returns_the_imposed_phase(rng):
    k, n_v = 50, 16
    z0 = (rng.standard_normal((k, n_v)) + 1j * rng.standard_normal((k, n_v))).astype(np.complex64)
    phase = rng.uniform(-np.pi, np.pi, k)
    gain = rng.uniform(0.5, 2.0, (k, 1))  # amplitude changes between groups do not matter
    z1 = z0 * gain * np.exp(1j * phase)[:, None]
    measured = combined_phase_difference(z0, z1)
    assert measured.shape == (k,) and measured.dtype == np.float64
    np.testing.assert_allclose(np.angle(np.exp(1j * (measured - phase))), 0.0, atol=1e-6)  # complex64 inputs


def test_combined_phase_difference_weights_channels_equally(rng):
    """Docs/method.md (M35): every channel's phase difference counts once, whatever its power
    (the velocity model averages the channels' lines of sight uniformly). Channels of powers
    spread over 20 dB whose phase differences spread by 0.3 rad, the stronger ones larger:
    the combined phase is that of the unit phasors' mean, not the power-weighted one (which
    lies 0.1 rad away here), and a dead channel (zero value) adds nothing."""
    d = np.linspace(0.1, 0.4, 8)
    power = np.geomspace(0.01, 1.0, 8)
    z0 = (np.sqrt(power) * np.exp(1j * rng.uniform(-np.pi, np.pi, 8)))[None]
    z1 = z0 * np.exp(1j * d)
    measured = combined_phase_difference(z0, z1)[0]
    assert measured == pytest.approx(float(np.angle(np.mean(np.exp(1j * d)))), abs=1e-12)
    assert abs(measured - np.angle(np.sum(power * np.exp(1j * d)))) > 0.03
    dead0, dead1 = np.hstack([z0, [[0j]]]), np.hstack([z1, [[0j]]])
    assert combined_phase_difference(dead0, dead1)[0] == pytest.approx(measured, abs=1e-12)


# -- effective directions: exact path rates against the first-order model ------------------

PHASE_CENTRES = [
    ArrayGeometry.ura().element_positions_m.mean(axis=0),  # the Table I 8 x 8 URA: ~1 cm
    np.array([0.02, 0.06, -0.04]),  # a larger, off-plane array
]


def _half_path(points):
    """(|s| + |s - p_c|) / 2 of radar-frame points (..., 3): transmitter at the origin."""
    return lambda p_c: (np.linalg.norm(points, axis=-1) + np.linalg.norm(points - p_c, axis=-1)) / 2


def _measured_u_dot_v(world, motion, p_c, dt=1e-5):
    """``-d/dt (|s| + |s - p_c|) / 2`` at t = 0 by central differences of the exact geometry."""
    pose = motion.poses([-dt, dt])
    local = [(world - q[:3, 3]) @ q[:3, :3] for q in pose]  # R_t^T (x - t_t)
    before, after = (_half_path(p)(p_c) for p in local)
    return -(after - before) / (2 * dt)


def test_effective_directions_formula(rng):
    u = _unit(rng, 20)
    ranges = rng.uniform(1.0, 50.0, 20)
    p_c = np.array([0.01, 0.05, -0.03])
    projector = np.eye(3)[None] - u[:, :, None] * u[:, None, :]
    expected = u + (projector @ p_c) / (2 * ranges[:, None])
    np.testing.assert_allclose(effective_directions(u, ranges, p_c), expected, rtol=1e-12, atol=1e-15)
    # The correction is perpendicular to u and falls as 1/R.
    far = effective_directions(u, ranges * 1e3, p_c)
    np.testing.assert_allclose(np.sum((far - u) * u, axis=1), 0.0, atol=1e-15)
    np.testing.assert_allclose(far, u, atol=np.linalg.norm(p_c) / (2e3 * ranges.min()))


@pytest.mark.parametrize("p_c", PHASE_CENTRES, ids=["ura", "offset"])
@pytest.mark.parametrize("range_m", [2.0, 8.0, 30.0])
def test_effective_directions_match_exact_path_rates(rng, p_c, range_m):
    k = 40
    u_c = _unit(rng, k)
    world = p_c + range_m * u_c  # points seen at range R from the phase centre at t = 0
    motion = ConstantTwistMotion(TRUE_V, [0.0, 0.0, 0.0])
    measured = _measured_u_dot_v(world, motion, p_c)
    model = effective_directions(u_c, np.full(k, range_m), p_c) @ TRUE_V
    eps = np.linalg.norm(p_c) / range_m
    # Second-order remainder: expanding s / |s| with s = p_c + R u_c in eps = |p_c| / R, the
    # eps^2 term of the half-sum has norm at most sin(a) sqrt(1 - 3/4 sin^2 a) / 2 <= 0.29 eps^2
    # (a the angle between u_c and p_c), so 0.4 eps^2 |v| leaves room for the eps^3 terms.
    bound = 0.4 * eps**2 * np.linalg.norm(TRUE_V)
    model_error = np.max(np.abs(measured - model))
    assert model_error < bound
    # The plain direction misses the first-order term (P p_c . v) / (2 R), of order eps |v| / 2.
    plain_error = np.max(np.abs(measured - u_c @ TRUE_V))
    assert plain_error > 0.1 * eps * np.linalg.norm(TRUE_V)
    assert plain_error > 3 * model_error


def test_effective_direction_error_is_second_order(rng):
    p_c = PHASE_CENTRES[1]
    u_c = _unit(rng, 30)
    motion = ConstantTwistMotion(TRUE_V, [0.0, 0.0, 0.0])
    errors = []
    for range_m in (4.0, 8.0):
        measured = _measured_u_dot_v(p_c + range_m * u_c, motion, p_c)
        errors.append(np.abs(measured - effective_directions(u_c, np.full(30, range_m), p_c) @ TRUE_V))
    ratio = np.median(errors[0] / errors[1])
    assert 3.0 < ratio < 5.0  # doubling R quarters the error


def test_rotation_phase_term_formula(rng):
    u = _unit(rng, 10)
    omega, p_c = np.array([0.3, -0.2, 0.5]), np.array([0.0, 0.05, 0.02])
    expected = np.array([uk @ np.cross(omega, p_c) / 2 for uk in u])
    np.testing.assert_allclose(rotation_phase_term_mps(u, omega, p_c), expected, rtol=1e-12)


@pytest.mark.parametrize("p_c", PHASE_CENTRES, ids=["ura", "offset"])
def test_rotation_phase_term_matches_exact_path_rates(rng, p_c):
    # Rotation about the transmitter leaves |s| unchanged and moves |s - p_c| at the rate
    # -u_c . (omega x p_c): the half path is exactly the rotation term, at any range.
    k = 30
    u_c = _unit(rng, k)
    omega = np.array([0.3, -0.4, 0.6])
    world = p_c + rng.uniform(2.0, 30.0, (k, 1)) * u_c
    turning = _measured_u_dot_v(world, ConstantTwistMotion([0.0, 0.0, 0.0], omega), p_c)
    np.testing.assert_allclose(turning, rotation_phase_term_mps(u_c, omega, p_c), rtol=0, atol=1e-9)
    # Both together: effective directions plus the rotation term, to second order in |p_c| / R.
    both = _measured_u_dot_v(world, ConstantTwistMotion(TRUE_V, omega), p_c)
    ranges = np.linalg.norm(world - p_c, axis=1)
    model = effective_directions(u_c, ranges, p_c) @ TRUE_V + rotation_phase_term_mps(u_c, omega, p_c)
    bound = 0.4 * (np.linalg.norm(p_c) / ranges) ** 2 * np.linalg.norm(TRUE_V)  # as above
    assert np.all(np.abs(both - model) < bound)


# -- pattern search on the Eq. 27 cost ----------------------------------------------------


def _ratios(u, velocity, separation, n_virtual=4, offsets=None, wavelength_m=None):
    """Noiseless Eq. 25 ratios ``P_kp = exp(j 4 pi T du (u_k . v + offset_k) / lambda)``, (k, n_virtual)."""
    lam = RADAR.wavelength_m if wavelength_m is None else wavelength_m
    uv = u @ velocity + (0.0 if offsets is None else offsets)
    phase = 4 * np.pi * RADAR.pri_s * separation * uv / lam
    return np.repeat(np.exp(1j * phase)[:, None], n_virtual, axis=1)


@pytest.mark.parametrize("separation", [64, 192])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pattern_search_converges_from_a_nearby_start(separation, seed):
    rng = np.random.default_rng(seed)
    u = _unit(rng, 30)
    step = rng.standard_normal(3)
    start = TRUE_V + 0.1 * step / np.linalg.norm(step)
    velocity, info = pattern_search_velocity(_ratios(u, TRUE_V, separation), u, RADAR, separation, start)
    np.testing.assert_allclose(velocity, TRUE_V, rtol=0, atol=1e-5)
    assert info["iterations"] < 400
    assert info["cost"] < 1e-8


def test_pattern_search_honours_offsets_and_wavelengths(rng):
    separation = 192
    u = _unit(rng, 30)
    offsets = rotation_phase_term_mps(u, np.array([0.3, -0.2, 0.5]), np.array([0.0, 0.05, 0.02]))
    lam = SPEED_OF_LIGHT_MPS / effective_carrier_hz(RADAR, rng.uniform(2.0, 60.0, 30))
    ratios = _ratios(u, TRUE_V, separation, offsets=offsets, wavelength_m=lam)
    start = TRUE_V + np.array([0.06, -0.05, 0.04])
    velocity, _ = pattern_search_velocity(
        ratios, u, RADAR, separation, start, offsets_mps=offsets, wavelength_m=lam
    )
    np.testing.assert_allclose(velocity, TRUE_V, rtol=0, atol=1e-5)
    # Ignoring the offsets biases the estimate by far more than the tolerance.
    biased, _ = pattern_search_velocity(ratios, u, RADAR, separation, start, wavelength_m=lam)
    assert np.linalg.norm(biased - TRUE_V) > 1e-3


def test_pattern_search_does_not_modify_start(rng):
    u = _unit(rng, 30)
    start = TRUE_V + 0.05
    before = start.copy()
    pattern_search_velocity(_ratios(u, TRUE_V, 64), u, RADAR, 64, start)
    np.testing.assert_array_equal(start, before)
