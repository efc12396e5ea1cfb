"""The proposed estimator end to end: raw frames from the exact simulator to (v, omega)."""

import numpy as np
import pytest
from conftest import case_a_frames

from radar_odom import (
    ArrayGeometry,
    ConfigError,
    ConstantTwistMotion,
    Frame,
    RadarConfig,
    SimulationConfig,
    draw_case_a,
    simulate_frame,
)
from radar_odom.egomotion.base import ESTIMATORS, EgoMotion, estimate, make_estimator
from radar_odom.egomotion.translation import ambiguity_period_mps
from radar_odom.egomotion.base import UNOBSERVED_VARIANCE
from radar_odom.egomotion.yuan import YuanConfig, YuanEstimator
from radar_odom.metrics import (
    fraction_above,
    rotation_claim_fraction,
    rotation_nees,
    velocity_nees,
    velocity_nees_values,
)
from scipy.stats import chi2

RADAR = RadarConfig()
# One ambiguity period of the phase difference for the default groups (u1 - u0 = 192).
PERIOD_MPS = ambiguity_period_mps(RADAR, 192)


def _frames(seed, n, **draw):
    return case_a_frames(seed, n, noise_seed_stride=1000, **draw)


@pytest.fixture(scope="module")
def case_a():
    return _frames(7, 4, n_targets=50)


def _errors(result: EgoMotion, motion: ConstantTwistMotion):
    return result.velocity_mps - motion.velocity_mps, result.angular_velocity_radps - motion.angular_velocity_radps


def test_registered_and_one_call(case_a):
    assert "yuan" in ESTIMATORS
    frame, motion = case_a[0]
    result = estimate(frame)  # default method
    assert result.valid and result.method == "yuan"
    ev, _ = _errors(result, motion)
    assert np.all(np.abs(ev) < 0.01 * PERIOD_MPS)


def test_case_a_accuracy(case_a):
    """Velocity within 1 % of one ambiguity period (5 mm/s); rates within 0.05 rad/s (the bar)."""
    est = YuanEstimator()
    for frame, motion in case_a:
        r = est.process_frame(frame)
        ev, ew = _errors(r, motion)
        assert r.valid
        assert np.all(np.abs(ev) < 0.01 * PERIOD_MPS), ev
        assert np.all(np.abs(ew) < 0.05), ew
        # Time of the estimate: the midpoint between the two groups' centres.
        assert r.time_s == pytest.approx(RADAR.pri_s * (0 + 192 + 63) / 2)


def test_covariance_is_data_driven_and_honest(case_a):
    est = YuanEstimator()
    results = [est.process_frame(frame) for frame, _ in case_a]
    truth = [np.concatenate([m.velocity_mps, m.angular_velocity_radps]) for _, m in case_a]
    for r in results:
        cov = r.covariance
        np.testing.assert_allclose(cov, cov.T, atol=1e-18)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
    # The mean of four consistent 3-dof NEES is chi^2(12) / 4: outside its 0.1 % - 99.9 % range
    # (0.55 - 8.2) the covariance is off by a factor of about 2 or more.
    lo, hi = chi2.ppf([0.001, 0.999], 12) / 4
    assert lo < velocity_nees(results, truth) < hi
    assert rotation_claim_fraction(results) == 1.0  # case A: 50 static targets, rotation observable
    assert lo < rotation_nees(results, truth) < hi
    # Lower SNR -> larger claimed uncertainty, from the same scene.
    d = draw_case_a(np.random.default_rng(3), 50)
    hi_snr = est.process_frame(simulate_frame(d.scatterers, d.motion, RADAR, config=SimulationConfig(snr_db=20), rng=1))
    lo_snr = est.process_frame(simulate_frame(d.scatterers, d.motion, RADAR, config=SimulationConfig(snr_db=-15), rng=1))
    assert np.all(lo_snr.std[:3] > hi_snr.std[:3])


def test_each_correction_matters(case_a):
    """Turning off a section-6 correction makes the velocity worse on the same frames."""

    def rms(**options):
        est = YuanEstimator(**options)
        errs = [_errors(est.process_frame(f), m)[0] for f, m in case_a]
        return float(np.sqrt(np.mean(np.square(errs))))

    base = rms()
    assert rms(time_alignment=False) > 3 * base
    assert rms(window="none") > 3 * base
    assert rms(phase_centre_correction=False) > 3 * base
    assert rms(carrier_correction=False) > 1.1 * base  # about 1 mm/s at the far end
    assert rms(angle_cost="eq24") > 1.5 * base


def test_paper_modes_run_within_their_accuracy(case_a):
    frame, motion = case_a[1]
    ps = YuanEstimator(solver="pattern-search").process_frame(frame)
    ev, ew = _errors(ps, motion)
    assert ps.valid and np.all(np.abs(ev) < 0.02 * PERIOD_MPS) and np.all(np.abs(ew) < 0.05)
    kab = YuanEstimator(rotation="kabsch").process_frame(frame)
    _, ew = _errors(kab, motion)
    assert kab.valid and np.all(np.abs(ew) < 0.3)  # the paper's Kabsch is weak: 0.035-0.06 rad/s mean


def test_moving_targets_are_rejected():
    frames = _frames(11, 3, n_targets=60, moving_fraction=0.3)
    for frame, motion in frames:
        r = YuanEstimator().process_frame(frame)
        ev, ew = _errors(r, motion)
        assert r.valid and np.all(np.abs(ev) < 0.01 * PERIOD_MPS), ev
        # A claimed rotation is right within the bar; an unclaimed one is 0 and claims nothing.
        if r.diagnostics["rotation_claimed"]:
            assert np.all(np.abs(ew) < 0.05), ew
        else:
            assert np.all(r.angular_velocity_radps == 0) and np.all(np.diag(r.covariance)[3:] >= 1.0)


def test_a_mover_aliased_onto_the_static_pattern_is_caught():
    """A target moving at a whole number of ambiguity periods has a static-looking phase;
    its own Doppler bin gives it away (dense scene, 150 targets, 30 % moving)."""
    frame, motion = _frames(11, 1, n_targets=150, moving_fraction=0.3)[0]
    r = YuanEstimator().process_frame(frame)
    ev, _ = _errors(r, motion)
    assert r.valid and np.all(np.abs(ev) < 0.01 * PERIOD_MPS), ev
    # On the first group's coarse bins (the paper's detection) it is the per-cell gate that
    # catches the mover: without the window (with it the robust fit happens to drop such cells
    # on this frame), a cell whose phase velocity is whole periods from its own Doppler value
    # is a velocity inlier without the gate, and never with it.
    gated_est = YuanEstimator(span_detection=False, window="none")
    short = gated_est.process_frame(frame)
    ev_short = _errors(short, motion)[0]
    assert short.valid and np.all(np.abs(ev_short) < 0.01 * PERIOD_MPS), ev_short
    loose_est = YuanEstimator(doppler_gate_mps=10.0, doppler_gate_bins=float("inf"), span_detection=False, window="none")
    assert loose_est.process_frame(frame).valid

    cells = loose_est.last_cells
    aliased = np.abs(cells.fine_mps - cells.coarse_mps) > PERIOD_MPS / 2
    assert np.count_nonzero(cells.velocity_inliers & aliased) >= 1
    # ... and it costs accuracy (measured 9.1 against 3.6 mm/s; with the Hann window, where
    # the robust fit drops those cells itself, 1.6 against 2.0).
    assert np.max(np.abs(_errors(loose_est.process_frame(frame), motion)[0])) > 2 * np.max(np.abs(ev_short))


def test_conjugate_convention_is_read_as_named(case_a):
    """Conjugated samples (positive beat frequency) are read by the radar's ``beat_sign``: with it
    the estimate is as accurate as from the default convention; read with the wrong sign, the
    same samples give a velocity off by metres per second (the Doppler sign flips)."""
    frame, motion = case_a[2]
    conj_radar = RadarConfig(**{**RADAR.__dict__, "beat_sign": 1})
    conj = Frame(np.conj(frame.cube), conj_radar, frame.array, frame.start_time_s, frame.truth)
    right = YuanEstimator().process_frame(conj)
    ev, ew = _errors(right, motion)
    assert right.valid and np.all(np.abs(ev) < 0.01 * PERIOD_MPS) and np.all(np.abs(ew) < 0.05), (ev, ew)
    misread = YuanEstimator().process_frame(Frame(np.conj(frame.cube), RADAR, frame.array, frame.start_time_s))
    assert not misread.valid or np.max(np.abs(misread.velocity_mps - motion.velocity_mps)) > 1.0


def test_tdm_mimo_array():
    """4 TX x 4 RX: with TDM each channel's slot adds the Doppler phase of its time offset
    (0.4 rad between slots here); the estimator removes it, so TDM and simultaneous channels
    give the same estimate."""
    lam = RADAR.wavelength_m
    rx = [[0, 0, 0], [0, lam / 2, 0], [0, 0, lam / 2], [0, lam / 2, lam / 2]]
    tx = [[0, 0, 0], [0, lam, 0], [0, 0, lam], [0, lam, lam]]  # a 4 x 4 virtual grid
    d = draw_case_a(np.random.default_rng(5), 60)
    results = []
    for slot in (None, 4e-6):
        array = ArrayGeometry.mimo(tx, rx, tdm_slot_s=slot, radar=RADAR)
        frame = simulate_frame(d.scatterers, d.motion, RADAR, array, rng=2)
        results.append(YuanEstimator().process_frame(frame))
    simultaneous, tdm = results
    assert tdm.valid and simultaneous.valid
    # Without the slot compensation the velocities differ by centimetres per second.
    np.testing.assert_allclose(tdm.velocity_mps, simultaneous.velocity_mps, atol=2e-3)
    ev, ew = _errors(tdm, d.motion)
    assert np.all(np.abs(ev) < 0.1 * PERIOD_MPS)  # a 4 x 4 aperture
    # Its rotation is weak: claimed, it must be right; else 0 with no claim.
    assert np.all(np.abs(ew) < 0.1) if tdm.diagnostics["rotation_claimed"] else np.all(tdm.angular_velocity_radps == 0)


def test_chirp_rate_updates(case_a):
    frame, motion = case_a[3]
    est = YuanEstimator()
    updates = list(est.iter_updates(frame, stride=32, separation=64))
    assert len(updates) == (256 - 64 - 64) // 32 + 1
    times = [u.time_s for u in updates]
    assert np.all(np.diff(times) == pytest.approx(32 * RADAR.pri_s))
    for u in updates:
        ev, _ = _errors(u, motion)
        # A 64-chirp baseline has a third of the phase lever arm of the default 192.
        assert u.valid and np.all(np.abs(ev) < 0.03 * PERIOD_MPS)
    with pytest.raises(ConfigError, match="do not fit"):
        next(est.iter_updates(frame, stride=8, separation=250))


class TestInvalidFrames:
    def test_nan_samples(self, case_a):
        frame, _ = case_a[0]
        cube = frame.cube.copy()
        cube[3, 10, 100] = np.nan
        r = YuanEstimator().process_frame(Frame(cube, frame.radar, frame.array))
        assert not r.valid
        assert np.all(np.isnan(r.twist)) and np.all(np.isinf(np.diag(r.covariance)))
        assert "non-finite" in r.diagnostics["reason"]

    def test_noise_only(self):
        rng = np.random.default_rng(0)
        cube = (rng.standard_normal((64, 256, 512)) + 1j * rng.standard_normal((64, 256, 512))).astype(np.complex64)
        r = YuanEstimator().process_frame(Frame(cube, RADAR, ArrayGeometry.ura()))
        assert not r.valid and r.n_detections < 6

    def test_dead_channel_is_left_out(self, case_a):
        frame, motion = case_a[0]
        cube = frame.cube.copy()
        cube[5] = 0
        r = YuanEstimator().process_frame(Frame(cube, frame.radar, frame.array))
        ev, _ = _errors(r, motion)
        assert r.valid and np.all(np.abs(ev) < 0.01 * PERIOD_MPS)

    def test_too_few_live_channels(self, case_a):
        frame, _ = case_a[0]
        cube = np.zeros_like(frame.cube)
        cube[:2] = frame.cube[:2]
        r = YuanEstimator().process_frame(Frame(cube, frame.radar, frame.array))
        assert not r.valid


def test_configuration_errors():
    with pytest.raises(ConfigError, match="rotation"):
        YuanConfig(rotation="svd")
    with pytest.raises(ConfigError, match="group_length"):
        YuanConfig(group_length=0)
    with pytest.raises(ConfigError, match="do not fit"):
        YuanConfig(group_length=200, separation=100).groups(256)
    with pytest.raises(ConfigError, match="unknown estimator"):
        make_estimator("nope")
    with pytest.raises(ConfigError, match="either config or keyword"):
        YuanEstimator(YuanConfig(), window="none")
    for name, bad in (("doppler_gate_bins", -0.1), ("coarse_threshold_bins", float("nan")),
                      ("covariance_scale_quantile", 1.5), ("covariance_scale_quantile", True)):
        with pytest.raises(ConfigError, match=name):
            YuanConfig(**{name: bad})


def test_covariance_scale_choices(case_a):
    """The 95 % bound of the residual scale (q = 0.05) against the t-distribution's
    nu / (nu - 2): the factors, and a larger velocity covariance with the bound."""
    from radar_odom.egomotion.yuan import _scale_factor

    assert _scale_factor(10, None) == pytest.approx(10 / 8)
    assert _scale_factor(10, 0.05) == pytest.approx(10 / chi2.ppf(0.05, 10))
    assert _scale_factor(2, None) == pytest.approx(2 / chi2.ppf(0.05, 2))  # nu / (nu - 2) is infinite
    frame, _ = case_a[0]
    t = YuanEstimator(window="hann").process_frame(frame)
    bound = YuanEstimator(window="hann", covariance_scale_quantile=0.05).process_frame(frame)
    np.testing.assert_array_equal(t.velocity_mps, bound.velocity_mps)
    # Only the fit's own part scales (the common error and the rotation coupling do not).
    assert np.all(np.diag(bound.covariance)[:3] >= np.diag(t.covariance)[:3])
    assert np.trace(bound.covariance[:3, :3]) > np.trace(t.covariance[:3, :3])


def test_auto_window_in_a_dense_scene():
    """500 targets, 40 % moving (case B): Hann main lobes merge cells; the unwindowed
    spectrum is then the better one, and `auto` finds it from the claimed uncertainty."""
    from radar_odom.montecarlo import CASES, TrialSpec, simulate_trial

    point = CASES["B"].points[2]
    assert point.label == "40%"
    frame, motion = simulate_trial(TrialSpec(0, 2, 1, point, RADAR, ("yuan",)))
    from radar_odom.egomotion.yuan import _velocity_spread

    auto = YuanEstimator().process_frame(frame)
    hann = YuanEstimator(window="hann").process_frame(frame)
    none = YuanEstimator(window="none").process_frame(frame)
    assert auto.valid and hann.valid and none.valid
    # auto returns the window whose fit claims the smaller spread, and widens its covariance
    # by the two windows' disagreement.
    chosen, other = (none, hann) if _velocity_spread(none) < _velocity_spread(hann) else (hann, none)
    assert auto.diagnostics["window"] == chosen.diagnostics["window"]
    np.testing.assert_array_equal(auto.velocity_mps, chosen.velocity_mps)
    d = chosen.velocity_mps - other.velocity_mps
    np.testing.assert_allclose(auto.covariance[:3, :3], chosen.covariance[:3, :3] + np.outer(d, d) / 2, rtol=1e-12)
    ev = _errors(auto, motion)[0]
    assert np.max(np.abs(ev)) < 0.05 * PERIOD_MPS
    assert ev @ np.linalg.solve(auto.covariance[:3, :3], ev) < chi2.ppf(0.999, 3)


def test_invalid_result_json_says_why(case_a):
    frame, _ = case_a[0]
    cube = frame.cube.copy()
    cube[0, 0, 0] = np.inf
    out = YuanEstimator().process_frame(Frame(cube, frame.radar, frame.array)).to_json()
    assert out["valid"] is False and "non-finite" in out["reason"]
    assert out["velocity_mps"] == [None, None, None]


def test_doppler_gate_keeps_consistent_phase_velocities(case_a):
    # Case A: phase and Doppler-bin velocities agree, the phase one (mm/s) is kept.
    for frame, motion in case_a:
        result = YuanEstimator().process_frame(frame)
        assert result.diagnostics["velocity_source"] == "phase"
        # The Doppler-bin velocity agrees with the phase one within a tenth of a 64-chirp bin
        # (1.52 m/s): the sub-bin interpolation's bias is a few cm/s.
        bin_mps = frame.radar.velocity_resolution_mps(YuanConfig().group_length)
        assert result.diagnostics["doppler_gap_mps"] < bin_mps / 10


def test_doppler_gate_falls_back_to_the_doppler_velocity(case_a):
    # A gate that nothing passes: the frame reports the Doppler-bin velocity, whose error
    # is bounded by a fraction of a 64-chirp Doppler bin, with a covariance to match.
    frame, motion = case_a[0]
    strict = YuanEstimator(max_doppler_disagreement=1e-12, doppler_disagreement_floor_mps=0.0).process_frame(frame)
    phase = YuanEstimator().process_frame(frame)
    assert strict.valid and strict.diagnostics["velocity_source"] == "doppler"
    bin_mps = frame.radar.velocity_resolution_mps(YuanConfig().group_length)
    err = strict.velocity_mps - motion.velocity_mps
    assert np.all(np.abs(err) < bin_mps / 10), err
    # The Doppler-bin velocity is the coarser one, and its claimed covariance covers its error
    # (chi^2(3) 99 % point).
    assert np.max(np.abs(err)) > np.max(np.abs(phase.velocity_mps - motion.velocity_mps))
    assert err @ np.linalg.solve(strict.covariance[:3, :3], err) < chi2.ppf(0.99, 3)
    assert np.trace(strict.covariance[:3, :3]) > 2 * np.trace(phase.covariance[:3, :3])
    with pytest.raises(Exception, match="max_doppler_disagreement"):
        YuanConfig(max_doppler_disagreement=-1.0)


def test_an_implausible_rotation_is_reported_as_unobserved(case_a):
    # A bound below the case-A rates (up to 0.26 rad/s) makes every fit "implausible": the
    # rotation claims nothing and corrects nothing. The velocity then keeps the rotation term
    # u . (omega x p_c) / 2, at most |p_c| |omega| / 2 = 1.3 mm/s here, and its covariance
    # carries that term for a rate of rate_prior_std_radps.
    frame, motion = case_a[0]
    normal = YuanEstimator().process_frame(frame)
    capped = YuanEstimator(max_rate_radps=1e-6).process_frame(frame)
    assert normal.diagnostics["rotation_claimed"] and not capped.diagnostics["rotation_claimed"]
    assert "implausible" in capped.diagnostics["rotation_claim"]
    p_c = np.linalg.norm(frame.array.element_positions_m.mean(axis=0))
    bound = p_c * np.linalg.norm(motion.angular_velocity_radps) / 2
    assert np.max(np.abs(capped.velocity_mps - normal.velocity_mps)) < 1.5 * bound
    np.testing.assert_array_equal(capped.angular_velocity_radps, np.zeros(3))
    np.testing.assert_array_equal(np.diag(capped.covariance)[3:], UNOBSERVED_VARIANCE)
    assert np.all(capped.covariance[:3, 3:] == 0)
    wide = YuanEstimator(max_rate_radps=1e-6, rate_prior_std_radps=5.0).process_frame(frame)
    assert np.trace(wide.covariance[:3, :3]) > np.trace(capped.covariance[:3, :3])


def test_an_unsupported_rotation_is_declared_unobserved(case_a):
    """A rate uncertainty bound no fit meets, or too few rotation inliers, leaves the rotation
    unclaimed: value 0, variance UNOBSERVED_VARIANCE; the case-A fits themselves pass."""
    frame, motion = case_a[1]
    normal = YuanEstimator().process_frame(frame)
    _, ew = _errors(normal, motion)
    assert normal.diagnostics["rotation_claimed"] and np.all(np.abs(ew) < 0.05)
    assert np.all(normal.std[3:] < YuanConfig().max_rate_std_radps)
    for options, reason in (({"max_rate_std_radps": 1e-5}, "uncertainty"), ({"min_rotation_inliers": 500}, "inliers")):
        r = YuanEstimator(**options).process_frame(frame)
        assert r.valid and not r.diagnostics["rotation_claimed"] and reason in r.diagnostics["rotation_claim"]
        np.testing.assert_array_equal(r.angular_velocity_radps, np.zeros(3))
        assert np.all(np.diag(r.covariance)[3:] >= 1.0)
        assert rotation_claim_fraction([r]) == 0.0 and rotation_nees([r], [np.zeros(6)]) is None
    with pytest.raises(ConfigError, match="max_rate_std_radps"):
        YuanConfig(max_rate_std_radps=0.0)


def test_nees_metrics_by_hand():
    cov = np.diag([4e-4, 1e-4, 1e-4, 1e-2, 1e-2, 1e-2])
    e = np.array([0.02, 0.01, 0.0, 0.1, 0.0, 0.0])  # velocity NEES 1 + 1 + 0, rotation 1
    good = EgoMotion(0.0, e[:3], e[3:], cov, 10, True, "m", {"rotation_claimed": True})
    quiet = EgoMotion(0.0, 2 * e[:3], np.zeros(3), np.diag([4e-4, 1e-4, 1e-4, 1e6, 1e6, 1e6]), 10, True, "m")
    bad = EgoMotion.invalid(0.0, 0, "none")
    truth = np.zeros((3, 6))
    np.testing.assert_allclose(velocity_nees_values([good, quiet, bad], truth), [2.0, 8.0, np.nan])
    assert velocity_nees([good, quiet, bad], truth) == pytest.approx(5.0)
    assert rotation_nees([good, quiet, bad], truth) == pytest.approx(1.0)  # quiet claims none
    assert rotation_claim_fraction([good, quiet, bad]) == pytest.approx(0.5)
    assert fraction_above([2.0, 8.0, np.nan], 5.0) == pytest.approx(0.5)


@pytest.mark.parametrize(
    "bad_omega, bad_var",
    [
        ((0.0, 0.0, 40.0), 1e-6),  # beyond any plausible rate, claimed precise
        ((0.0, 0.0, 5.0), 1e2),  # a plausible value that the fit does not support (10 rad/s sigma)
    ],
)
def test_an_unchecked_first_pass_rotation_does_not_correct_the_velocity(case_a, monkeypatch, bad_omega, bad_var):
    """The second pass removes u . (omega x p_c) / 2 with the first pass's omega: a wrong or
    unsupported omega must not reach the velocity. About p_c = (0, 6.8, 6.8) mm, 40 rad/s of
    yaw would shift vx by 0.14 m/s and 5 rad/s by 17 mm/s, against a 5 mm/s bound."""
    frame, motion = case_a[0]
    real = YuanEstimator._rotation
    calls = []

    def wrong_first(self, *args):
        omega, cov, sens, inliers = real(self, *args)
        calls.append(1)
        if len(calls) == 1:
            return np.asarray(bad_omega), bad_var * np.eye(3), np.zeros((3, 3)), inliers
        return omega, cov, sens, inliers

    monkeypatch.setattr(YuanEstimator, "_rotation", wrong_first)
    r = YuanEstimator(window="hann").process_frame(frame)
    ev, _ = _errors(r, motion)
    assert r.valid and len(calls) >= 2
    assert np.all(np.abs(ev) < 0.01 * PERIOD_MPS), ev


def test_summed_power_os_cfar_detection_on_case_a(case_a):
    """Opt-in detection on the channel-summed power with OS-CFAR: more cells than the reference
    channel's CA-CFAR on the same frame, and the case-A accuracy bar still met."""
    frame, motion = case_a[3]
    ref = YuanEstimator().process_frame(frame)
    summed = YuanEstimator(detection="summed-os").process_frame(frame)
    ev, _ = _errors(summed, motion)
    assert summed.valid and np.all(np.abs(ev) < 0.01 * PERIOD_MPS), ev
    assert summed.diagnostics["velocity_inliers"] > ref.diagnostics["velocity_inliers"]
    with pytest.raises(ConfigError, match="detection"):
        YuanConfig(detection="max")


def test_span_detection_separates_scatterers_that_share_a_short_bin():
    """Case B, 500 targets, 60 % moving: in a 64-chirp group most range-Doppler cells hold
    several scatterers whose phases beat between the groups; detected and measured on the
    256 chirps the groups span, the cells resolve them. The velocity is then within 2 % of
    an ambiguity period (10 mm/s) on every axis, and at least three times closer than with
    the paper's first-group detection on the same frame."""
    from radar_odom.montecarlo import CASES, TrialSpec, simulate_trial

    point = CASES["B"].points[3]
    assert point.label == "60%"
    frame, motion = simulate_trial(TrialSpec(0, 3, 1, point, RADAR, ("yuan",)))
    span = YuanEstimator().process_frame(frame)
    short = YuanEstimator(span_detection=False).process_frame(frame)
    ev = _errors(span, motion)[0]
    assert span.valid and np.all(np.abs(ev) < 0.02 * PERIOD_MPS), ev
    ev_short = _errors(short, motion)[0] if short.valid else np.full(3, np.inf)
    assert np.max(np.abs(ev_short)) > 3 * np.max(np.abs(ev)), (ev, ev_short)


def test_auto_window_prefers_a_phase_velocity_that_agreed_with_its_doppler_one(case_a, monkeypatch):
    """With window="auto", an estimate that fell back to the Doppler bins (its phase velocity
    disagreed with its own Doppler one) loses to one whose phase velocity agreed, even when its
    fit claims the smaller spread; between two agreeing estimates the smaller spread wins."""
    frame, _ = case_a[0]
    real = YuanEstimator._estimate

    def fake(source_hann, fit_std_hann, fit_std_none):
        def estimate(self, frame, cfg):
            r = real(self, frame, cfg)
            hann = cfg.window == "hann"
            diag = dict(r.diagnostics, velocity_source=source_hann if hann else "phase",
                        velocity_inliers=20,
                        fit_velocity_covariance=np.eye(3) * (fit_std_hann if hann else fit_std_none) ** 2)
            return EgoMotion(r.time_s, r.velocity_mps, r.angular_velocity_radps, r.covariance, r.n_detections,
                             r.valid, r.method, diag)
        return estimate

    monkeypatch.setattr(YuanEstimator, "_estimate", fake("doppler", 1e-2, 5e-2))
    assert YuanEstimator().process_frame(frame).diagnostics["window"] == "none"
    monkeypatch.setattr(YuanEstimator, "_estimate", fake("phase", 1e-2, 5e-2))
    assert YuanEstimator().process_frame(frame).diagnostics["window"] == "hann"


def test_direction_rate_variance_ratio_recovers_the_growth():
    """Residuals drawn with variance c_k + rho q_k give back rho within the sampling error of
    400 cells (about 20 %); no growth is found where every rate is 0."""
    from radar_odom.egomotion.yuan import direction_rate_variance_ratio

    rng = np.random.default_rng(3)
    n = 400
    base = rng.uniform(1.0, 2.0, n)
    rates2 = rng.uniform(0.0, 6.0, n) ** 2
    for rho in (0.05, 0.2, 1.0):
        resid = rng.normal(0.0, np.sqrt(base + rho * rates2))
        got = direction_rate_variance_ratio(resid, base, rates2, np.zeros(n))
        assert 0.6 * rho < got < 1.6 * rho, (rho, got)
    assert direction_rate_variance_ratio(resid, base, np.zeros(n), np.zeros(n)) == 0.0


def test_direction_rate_variance_ratio_rarely_finds_growth_that_is_not_there():
    """Constant variances: a rho > 0 passes the likelihood-ratio test on about 5 % of frames of
    60 cells (binomial bound over 300 frames: at most 10 %), with skewed rates too."""
    from radar_odom.egomotion.yuan import direction_rate_variance_ratio

    rng = np.random.default_rng(11)
    found = 0
    for _ in range(300):
        base = rng.uniform(1.0, 2.0, 60)
        rates2 = rng.exponential(1.0, 60) ** 3  # most rates small, a few large
        found += direction_rate_variance_ratio(rng.normal(0.0, np.sqrt(base)), base, rates2, np.zeros(60)) > 0
    assert found <= 30, found


def test_rate_weights_units_and_the_shared_term():
    """On a weighted fit of cells whose variances grow with the rate, ``sigma * rate_std`` is
    the rate part's standard deviation in m/s, high-rate cells weigh less, and the shared term
    of the velocity covariance adds f(nu) G d d^T G^T exactly."""
    from radar_odom.egomotion.robust import plain_linear_fit
    from radar_odom.egomotion.yuan import _scale_factor, rate_weights

    rng = np.random.default_rng(5)
    n = 300
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    rates2 = rng.uniform(0.0, 5.0, n) ** 2
    floor, rho = 1e-3, 0.1  # m/s, and (relative) per (rad/s)^2
    std = floor * np.sqrt(1.0 + rho * rates2)
    v = np.array([1.0, -2.0, 0.5])
    y = a @ v + rng.normal(0.0, std)
    w0 = np.ones(n)
    fit = plain_linear_fit(a[:, None, :], y[:, None], dof_per_cell=1.0, weights=w0)
    w, rate_std = rate_weights(w0, rates2, fit, a)
    assert np.argmin(w) == np.argmax(rates2) and w.max() == pytest.approx(1.0)
    refit = plain_linear_fit(a[:, None, :], y[:, None], dof_per_cell=1.0, weights=w)
    rate_mps = refit.sigma * rate_std
    np.testing.assert_allclose(rate_mps[rates2 > 4], floor * np.sqrt(rho * rates2[rates2 > 4]), rtol=0.35)
    est = YuanEstimator()
    with_shared, _ = est._velocity_covariance(refit, a, np.zeros((n, 3)), w, rate_std)
    alone, _ = YuanEstimator(rate_error_shared=False)._velocity_covariance(refit, a, np.zeros((n, 3)), w, rate_std)
    gain = np.linalg.inv(refit.normal_matrix) @ (a * w[:, None]).T
    d = gain @ rate_mps
    np.testing.assert_allclose(with_shared - alone, _scale_factor(n - 3, None) * np.outer(d, d), rtol=1e-9, atol=1e-18)
    assert np.linalg.norm(d) > 1e-5  # not negligible: about 0.1 of the fit's own standard deviation here


def test_a_single_fast_cell_does_not_take_the_rate_growth():
    """Noiseless case-A frame (draw [0, 1]) whose one fast cell's residual made the growth run to
    its search bound: the Hann fit's spread then lost the window choice to 'none' (5 mm/s off).
    The growth is bounded at 10 times the base part on average, and the estimate stays at the
    geometry's floor (0.1 mm/s)."""
    d = draw_case_a(np.random.default_rng([0, 1]), 50)
    frame = simulate_frame(d.scatterers, d.motion, RADAR, ArrayGeometry.ura(radar=RADAR),
                           config=SimulationConfig(snr_db=None), rng=np.random.default_rng([0, 1, 1]))
    result = YuanEstimator().process_frame(frame)
    assert result.valid and np.max(np.abs(result.velocity_mps - d.motion.velocity_mps)) < 1e-3


def test_no_growth_leaves_the_estimate_as_without_rate_weights():
    """A frame whose residuals show no direction-rate growth (noiseless case-A draw [0, 0]) gets
    exactly the estimate of ``rate_weighting=False``: no refit, hence no new RANSAC draw."""
    d = draw_case_a(np.random.default_rng([0, 0]), 50)
    frame = simulate_frame(d.scatterers, d.motion, RADAR, ArrayGeometry.ura(radar=RADAR),
                           config=SimulationConfig(snr_db=None), rng=np.random.default_rng([0, 0, 1]))
    rated = YuanEstimator().process_frame(frame)
    plain = YuanEstimator(rate_weighting=False, rate_error_shared=False).process_frame(frame)
    np.testing.assert_array_equal(rated.velocity_mps, plain.velocity_mps)
    np.testing.assert_array_equal(rated.covariance, plain.covariance)


def _crossing_cells(compensate: bool):
    """Noiseless frame of 40 isolated static scatterers (2-30 m) seen at 19.4 m/s mostly across
    the boresight; per cell: range, and (measured - true) direction . v [m/s], for the long
    group's direction at the groups' mean time and for each short group at its own centre."""
    from radar_odom.egomotion.cells import measure_cells
    from radar_odom.scene import Scatterers, directions

    rng = np.random.default_rng(1)
    n = 40
    pos = rng.uniform(2.0, 30, n)[:, None] * directions(rng.uniform(-0.8, 0.8, n), rng.uniform(-0.2, 0.2, n))
    v = np.array([-4.0, 19.0, 0.0])
    frame = simulate_frame(
        Scatterers(pos, np.ones(n, complex)), ConstantTwistMotion(v, np.zeros(3)), config=SimulationConfig(snr_db=None)
    )
    cfg = YuanConfig(window="hann", line_of_sight_compensation=compensate, range_migration_compensation=compensate)
    u0, u1 = cfg.groups(RADAR.n_chirps)
    cells = measure_cells(frame, cfg.cells, (u0, u1), cfg.group_length)
    t_c = RADAR.n_samples / RADAR.sample_rate_hz / 2  # the fast-time window's centre

    def true_directions(t):
        s = pos - v * t
        return s / np.linalg.norm(s, axis=1, keepdims=True), s

    t_mid = RADAR.pri_s * (u0 + u1 + cfg.group_length) / 2 + t_c  # periodic Hann: centred on chirp N / 2
    u_mid, s_mid = true_directions(t_mid)
    which = np.argmin(np.linalg.norm(s_mid[None] - (cells.ranges_m[:, None] * cells.directions)[:, None], axis=2), axis=1)
    mid = np.einsum("kj,j->k", cells.directions - u_mid[which], v)
    groups = []
    for g, start in enumerate((u0, u1)):
        u_g, _ = true_directions(RADAR.pri_s * (start + cfg.group_length / 2) + t_c)
        groups.append((cells.group_directions[g] - u_g[which]) @ v)
    return cells.ranges_m, mid, np.array(groups)


def test_long_group_direction_of_a_crossing_scatterer():
    """Docs/method.md, Eqs. (M74) and (M75): over the 256 chirps of the long group a scatterer
    3 m away seen at 19.4 m/s changes its radial velocity by about 0.6 m/s (1.7 long-group
    bins), its line of sight turns by about 33 mrad and its range moves by half a range bin;
    its long-group direction is then off by millimetres per second in u . v (2-13 mm/s for the
    cells nearer than 8 m), while each 64-chirp group's direction is within half the per-cell
    model error of the weights (``cell_floor_mps`` / 2, 1.5 mm/s). With the quadratic phase
    removed and the range migration's amplitude made even, every near cell's long-group
    direction is at least four times closer to the truth and within the same 1.5 mm/s. Truth
    directions at the time the periodic Hann windows are centred on (chirp N / 2 of each group,
    the fast-time window's middle sample)."""
    r, plain, groups = _crossing_cells(False)
    bound = YuanConfig().cell_floor_mps / 2
    near = r < 8
    assert np.count_nonzero(near) >= 6
    assert np.max(np.abs(groups[:, near])) < bound, groups[:, near]
    assert np.max(np.abs(plain[near])) > 4 * bound, plain[near]
    r2, compensated, _ = _crossing_cells(True)
    near2 = r2 < 8
    assert np.allclose(np.sort(r[near]), np.sort(r2[near2]), atol=1e-4)  # the same cells
    assert np.max(np.abs(compensated[near2])) < bound, compensated[near2]
    assert np.all(np.abs(compensated[near2])[np.argsort(r2[near2])] < np.abs(plain[near])[np.argsort(r[near])] / 4)


def _near_cell_error(compensate: bool, range_m: float) -> float:
    """(fine - a . v_true) [m/s] of one isolated scatterer at ``range_m``, 50 deg off the
    boresight, seen at 21 m/s along the array's y axis (six far scatterers make the frame
    estimable); noiseless."""
    from radar_odom.egomotion.cells import measure_cells
    from radar_odom.egomotion.translation import combined_phase_difference, resolve_ambiguity
    from radar_odom.scene import Scatterers, directions

    far = np.array([20, 23.5, 27, 30.5, 34, 37.5])[:, None] * directions(
        np.deg2rad([-40.0, -20, 0, 15, 35, 50]), np.zeros(6)
    )
    pos = np.vstack([range_m * directions(np.deg2rad([50.0]), np.zeros(1)), far])
    v = np.array([0.0, 21.0, 0.0])
    frame = simulate_frame(
        Scatterers(pos, np.ones(len(pos), complex)), ConstantTwistMotion(v, np.zeros(3)),
        config=SimulationConfig(snr_db=None),
    )
    cfg = YuanConfig(window="hann", range_migration_compensation=compensate)
    u0, u1 = cfg.groups(RADAR.n_chirps)
    cells = measure_cells(frame, cfg.cells, (u0, u1), cfg.group_length)
    k = int(np.argmin(np.abs(cells.ranges_m - range_m)))
    phase = combined_phase_difference(cells.values[0][k : k + 1], cells.values[-1][k : k + 1])
    fine = resolve_ambiguity(phase, cells.coarse_mps[k : k + 1], RADAR, u1 - u0, cells.wavelengths_m[k : k + 1])[0]
    return float(fine - cells.effective_directions[k] @ v)


def test_range_migration_of_a_near_scatterer():
    """Docs/method.md, Eq. (M75): a scatterer 3.3 m away closing at 16 m/s moves by 0.55 range
    bins over the long group, so its amplitude in its range bin rises or falls across the
    chirps depending on where in the bin it sits; with each channel's slightly different
    Doppler that turns into a direction error. Swept through one range bin, the cell's
    residual at the true velocity then spans more than the per-cell model error
    (``cell_floor_mps``, 3 mm/s; measured -2.6 to +2.8 mm/s); with the migration weights it is
    within a sixth of it at every position and depends on the position by less than 0.2 mm/s
    (measured -0.10 to -0.24 mm/s with the channels weighted equally in (M35); -0.17 to -0.20
    with the power weights used before: equal weights let the near cell's channels, whose
    amplitudes the migration shapes differently, count alike)."""
    floor = YuanConfig().cell_floor_mps
    ranges = 3.3 + np.arange(9) * RADAR.range_resolution_m / 8
    plain = np.array([_near_cell_error(False, r) for r in ranges])
    weighted = np.array([_near_cell_error(True, r) for r in ranges])
    assert np.ptp(plain) > floor, plain
    assert np.max(np.abs(weighted)) < floor / 6, weighted
    assert np.ptp(weighted) < 2e-4, weighted


def _leaked_cell(amplitude: float, doppler_bins: float, range_bins: float, phase: float) -> tuple[float, float]:
    """(fine - a . v_true, predicted leakage std) [m/s] of a cell of ``amplitude`` 15 m away,
    20 deg off the boresight, beside a unit scatterer ``doppler_bins`` long-group Doppler bins
    and ``range_bins`` range bins away at relative ``phase``; radar at 21 m/s along y, six far
    scatterers; noiseless."""
    from radar_odom.egomotion.cells import measure_cells
    from radar_odom.egomotion.translation import combined_phase_difference, resolve_ambiguity
    from radar_odom.scene import Scatterers, directions

    cfg = YuanConfig(window="hann", leakage_weighting=True)
    u0, u1 = cfg.groups(RADAR.n_chirps)
    v = np.array([0.0, 21.0, 0.0])
    phi = np.deg2rad(20.0)
    step = RADAR.velocity_resolution_mps(u1 - u0 + cfg.group_length)  # the long group's Doppler bin
    phi_j = np.arcsin(np.sin(phi) + doppler_bins * step / 21.0)
    far = np.array([30, 33.5, 37, 40.5, 44, 47.5])[:, None] * directions(
        np.deg2rad([-40.0, -20, 0, 15, 35, 50]), np.zeros(6)
    )
    pos = np.vstack([
        15.0 * directions(np.array([phi]), np.zeros(1)),
        (15.0 + range_bins * RADAR.range_resolution_m) * directions(np.array([phi_j]), np.zeros(1)),
        far,
    ])
    amps = np.array([amplitude, np.exp(1j * phase)] + [1.0] * 6, complex)
    frame = simulate_frame(
        Scatterers(pos, amps), ConstantTwistMotion(v, np.zeros(3)), config=SimulationConfig(snr_db=None)
    )
    cells = measure_cells(frame, cfg.cells, (u0, u1), cfg.group_length)
    near = np.abs(cells.ranges_m - 15.0) < 2 * RADAR.range_resolution_m
    for u_dot_v in (21.0 * np.sin(phi), 21.0 * np.sin(phi_j)):  # the pair is detected as two cells
        assert np.any(near & (np.abs(cells.coarse_mps - u_dot_v) < step / 2)), cells.coarse_mps[near]
    k = int(np.argmin(np.where(near, np.abs(cells.coarse_mps - 21.0 * np.sin(phi)), np.inf)))
    ph = combined_phase_difference(cells.values[0][k : k + 1], cells.values[-1][k : k + 1])
    fine = resolve_ambiguity(ph, cells.coarse_mps[k : k + 1], RADAR, u1 - u0, cells.wavelengths_m[k : k + 1])[0]
    return float(fine - cells.effective_directions[k] @ v), float(cells.leakage_mps[k])


@pytest.mark.slow
@pytest.mark.parametrize("amplitude, doppler_bins, range_bins", [(0.5, 3.0, 1.0), (0.7, 3.5, 0.5)])
def test_leakage_of_a_neighbour_predicts_the_cell_error(amplitude, doppler_bins, range_bins):
    """Docs/method.md, Eq. (M76): a cell beside a stronger scatterer of another Doppler carries
    that scatterer's tone, whose phase relative to the cell's is arbitrary. Over eight relative
    phases the spread of the cell's ``u . v`` error is the predicted leakage standard deviation
    to first order in the leaked amplitude (here 0.3-0.5 of the cell's, so within a factor 1.5;
    measured: 65 against 58 mm/s and 66 against 76 mm/s), and tens of millimetres per second
    (a far, isolated scatterer's error is well under 1 mm/s)."""
    out = np.array([_leaked_cell(amplitude, doppler_bins, range_bins, th) for th in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
    spread = float(np.sqrt(np.mean((out[:, 0] - out[:, 0].mean()) ** 2)))
    predicted = float(np.median(out[:, 1]))
    assert spread > 0.02, spread
    assert predicted / 1.5 < spread < 1.5 * predicted, (spread, predicted)


def test_leakage_weights_end_to_end(case_a):
    """The opt-in leakage weights (M76): the cells carry their leakage, the estimate stays
    valid and as accurate as the default on a case-A frame, and the flag is checked."""
    frame, motion = case_a[0]
    est = YuanEstimator(leakage_weighting=True, window="hann")
    result = est.process_frame(frame)
    ev, _ = _errors(result, motion)
    assert result.valid and np.all(np.abs(ev) < 0.01 * PERIOD_MPS), ev
    from radar_odom.egomotion.cells import measure_cells

    cfg = YuanConfig(leakage_weighting=True, window="hann")
    cells = measure_cells(frame, cfg.cells, cfg.groups(RADAR.n_chirps), cfg.group_length)
    assert cells.leakage_mps is not None and cells.leakage_mps.shape == (len(cells),)
    assert np.all(np.isfinite(cells.leakage_mps)) and np.all(cells.leakage_mps >= 0)
    assert measure_cells(frame, YuanConfig(window="hann").cells, cfg.groups(RADAR.n_chirps), cfg.group_length).leakage_mps is None
    with pytest.raises(ConfigError, match="leakage_weighting"):
        YuanConfig(leakage_weighting="yes")
