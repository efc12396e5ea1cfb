"""Two-dimensional CA-CFAR against statistics: false-alarm rates, detections, windows, errors."""

import warnings

import numpy as np
import pytest
from scipy import stats

from radar_odom.dsp.cfar import CfarConfig, Detections, ca_cfar_2d, cfar_threshold_factor, training_statistics
from radar_odom.errors import ConfigError, DataFormatError, RadarOdomError

N_RANGE, N_DOPPLER = 512, 64
FULL_RING = 21 * 13 - 5 * 5  # default window: (2 (2 + 8) + 1) x (2 (2 + 4) + 1) minus the 5 x 5 guard box


def _noise_map(rng, shape=(N_RANGE, N_DOPPLER), n_integrated=1, noise_power=1.0):
    """Sum over ``n_integrated`` channels of |complex white Gaussian|^2, each of mean ``noise_power``."""
    z = rng.standard_normal((n_integrated, *shape)) + 1j * rng.standard_normal((n_integrated, *shape))
    return (np.abs(z) ** 2).sum(axis=0) * (noise_power / 2)


def _complex_noise(rng, shape, noise_power):
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) * np.sqrt(noise_power / 2)


def _brute_force_training(power, config):
    """Mean and count of the training cells of every cell, one cell at a time."""
    n_range, n_doppler = power.shape
    (gr, gd), (hr, hd) = config.guard_cells, config.window_half_widths
    mean = np.full(power.shape, np.nan)
    count = np.zeros(power.shape, dtype=np.int64)
    for r in range(n_range):
        for d in range(n_doppler):
            total, n = 0.0, 0
            for dr in range(-hr, hr + 1):
                for dd in range(-hd, hd + 1):
                    if abs(dr) <= gr and abs(dd) <= gd:
                        continue
                    rr, cc = r + dr, d + dd
                    if not 0 <= rr < n_range:
                        continue
                    if config.wrap_doppler:
                        cc %= n_doppler
                    elif not 0 <= cc < n_doppler:
                        continue
                    total += power[rr, cc]
                    n += 1
            count[r, d] = n
            if n:
                mean[r, d] = total / n
    return mean, count


@pytest.mark.parametrize("n_integrated", [1, 8])
def test_false_alarm_rate_on_noise_matches_pfa(n_integrated):
    pfa = 1e-3
    config = CfarConfig(false_alarm_probability=pfa, local_maxima=False)
    margin = config.window_half_widths[0]  # rows with a full training window (Doppler wraps)
    n_alarms = n_cells = 0
    for seed in range(8):
        power = _noise_map(np.random.default_rng(seed), n_integrated=n_integrated)
        det = ca_cfar_2d(power, config, n_integrated=n_integrated)
        inside = (det.range_bins >= margin) & (det.range_bins < N_RANGE - margin)
        n_alarms += int(np.count_nonzero(inside))
        n_cells += (N_RANGE - 2 * margin) * N_DOPPLER
    expected = pfa * n_cells  # about 252
    rate = n_alarms / n_cells
    assert 0.5 < rate / pfa < 2.0
    assert abs(n_alarms - expected) < 4 * np.sqrt(expected)  # Poisson, 4 sigma


def test_false_alarm_rate_near_range_edges_uses_their_own_training_count():
    pfa = 1e-2
    config = CfarConfig(false_alarm_probability=pfa, local_maxima=False)
    margin = config.window_half_widths[0]
    _, counts = training_statistics(np.ones((N_RANGE, N_DOPPLER)), config)
    assert counts[0, 0] < counts[margin - 1, 0] < FULL_RING == counts[margin, 0]
    n_alarms = n_cells = 0
    for seed in range(8):
        power = _noise_map(np.random.default_rng(100 + seed))
        det = ca_cfar_2d(power, config)
        edge = (det.range_bins < margin) | (det.range_bins >= N_RANGE - margin)
        n_alarms += int(np.count_nonzero(edge))
        n_cells += 2 * margin * N_DOPPLER
    expected = pfa * n_cells  # about 102
    assert 0.5 < n_alarms / expected < 2.0
    assert abs(n_alarms - expected) < 4 * np.sqrt(expected)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_isolated_point_targets_are_found_at_their_cells(seed):
    rng = np.random.default_rng(seed)
    noise_power = 3.7
    snr_db = 15.0
    ranges = 25 + 45 * np.arange(10)
    dopplers = np.array([5, 20, 35, 50, 12, 27, 42, 57, 30, 45])
    spectrum = _complex_noise(rng, (N_RANGE, N_DOPPLER), noise_power)
    phases = rng.uniform(0, 2 * np.pi, ranges.size)
    spectrum[ranges, dopplers] += np.sqrt(10 ** (snr_db / 10) * noise_power) * np.exp(1j * phases)
    det = ca_cfar_2d(np.abs(spectrum) ** 2, CfarConfig(false_alarm_probability=1e-5))
    found = {(int(r), int(d)): i for i, (r, d) in enumerate(zip(det.range_bins, det.doppler_bins))}
    targets = list(zip(ranges.tolist(), dopplers.tolist()))
    assert all(t in found for t in targets)
    assert len(det) - len(targets) <= 2  # about 0.3 false alarms expected on 32768 cells
    idx = np.array([found[t] for t in targets])
    np.testing.assert_allclose(det.snr_db[idx], snr_db, atol=3.0)
    assert abs(np.mean(det.snr_db[idx]) - 10 * np.log10(10 ** (snr_db / 10) + 1)) < 1.0
    np.testing.assert_allclose(det.noise_power[idx], noise_power, rtol=0.3)


def _blob(center_power=1000.0, edge_power=400.0, corner_power=200.0):
    return np.array(
        [
            [corner_power, edge_power, corner_power],
            [edge_power, center_power, edge_power],
            [corner_power, edge_power, corner_power],
        ]
    )


def test_blob_is_reported_once_with_local_maxima():
    rng = np.random.default_rng(7)
    power = _noise_map(rng, (128, 64))
    power[59:62, 29:32] = _blob()

    def in_blob(det):
        mask = (np.abs(det.range_bins - 60) <= 1) & (np.abs(det.doppler_bins - 30) <= 1)
        return list(zip(det.range_bins[mask].tolist(), det.doppler_bins[mask].tolist()))

    assert in_blob(ca_cfar_2d(power)) == [(60, 30)]
    assert len(in_blob(ca_cfar_2d(power, CfarConfig(local_maxima=False)))) == 9


def test_blob_across_the_doppler_edge_is_reported_once_when_wrapping():
    rng = np.random.default_rng(8)
    power = _noise_map(rng, (128, 64))
    rows, cols = np.ix_([59, 60, 61], [63, 0, 1])
    power[rows, cols] = _blob()

    def near(det):
        mask = (np.abs(det.range_bins - 60) <= 1) & np.isin(det.doppler_bins, [62, 63, 0, 1, 2])
        return sorted(zip(det.range_bins[mask].tolist(), det.doppler_bins[mask].tolist()))

    assert near(ca_cfar_2d(power)) == [(60, 0)]
    # Without wrapping, bin 63 no longer sees bin 0 and becomes a local maximum of its own.
    assert near(ca_cfar_2d(power, CfarConfig(wrap_doppler=False))) == [(60, 0), (60, 63)]


def test_doppler_edge_training_count_with_and_without_wrap():
    ones = np.ones((N_RANGE, N_DOPPLER))
    _, wrapped = training_statistics(ones)
    _, clipped = training_statistics(ones, CfarConfig(wrap_doppler=False))
    mid = N_RANGE // 2
    assert wrapped[mid, 0] == wrapped[mid, N_DOPPLER - 1] == wrapped[mid, 32] == FULL_RING
    # Doppler bins 0..6 of the 21 rows, minus the guard cells at bins 0..2 of 5 rows
    assert clipped[mid, 0] == 21 * 7 - 5 * 3 == clipped[mid, N_DOPPLER - 1]
    assert clipped[mid, 32] == FULL_RING
    assert clipped[0, 0] == 11 * 7 - 3 * 3  # corner: range edge as well


def test_target_at_doppler_bin_zero_uses_the_wrapped_window():
    rng = np.random.default_rng(11)
    power = _noise_map(rng, (128, 64))
    power[40, 0] = power[90, 32] = 40.0
    alone = ca_cfar_2d(power, CfarConfig(false_alarm_probability=1e-5))
    assert {(40, 0), (90, 32)} <= set(zip(alone.range_bins.tolist(), alone.doppler_bins.tolist()))
    # An interferer that lies in the training ring of Doppler bin 0 only through the wrap.
    power[35:46, 59:61] = 40.0
    noise, counts = training_statistics(power)
    assert counts[40, 0] == counts[90, 32] == FULL_RING
    rows = np.arange(30, 51)[:, None]
    cols = np.arange(-6, 7) % 64
    in_guard = (np.abs(rows - 40) <= 2) & (np.abs(np.arange(-6, 7)) <= 2)
    expected_mean = power[rows, cols][~in_guard].sum() / FULL_RING
    assert noise[40, 0] == pytest.approx(expected_mean, rel=1e-12)
    clipped_noise, clipped_counts = training_statistics(power, CfarConfig(wrap_doppler=False))
    assert clipped_counts[40, 0] < FULL_RING
    assert noise[40, 0] > 3 * clipped_noise[40, 0]  # the interferer raises the wrapped estimate only

    def cells(det):
        return list(zip(det.range_bins.tolist(), det.doppler_bins.tolist()))

    wrapped = cells(ca_cfar_2d(power, CfarConfig(false_alarm_probability=1e-5)))
    clipped = cells(ca_cfar_2d(power, CfarConfig(false_alarm_probability=1e-5, wrap_doppler=False)))
    assert (90, 32) in wrapped and (90, 32) in clipped
    # With the wrap, the interferer across the Doppler edge masks the target at bin 0.
    assert (40, 0) not in wrapped
    assert (40, 0) in clipped


@pytest.mark.parametrize("wrap", [True, False])
def test_training_statistics_match_brute_force(wrap):
    rng = np.random.default_rng(3)
    power = rng.exponential(size=(23, 14))
    config = CfarConfig(guard_cells=(1, 2), training_cells=(3, 1), wrap_doppler=wrap)
    mean, count = training_statistics(power, config)
    ref_mean, ref_count = _brute_force_training(power, config)
    np.testing.assert_array_equal(count, ref_count)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-12)


def test_threshold_factor_is_the_classic_formula_for_one_channel():
    n = np.array([1, 2, 8, 24, 100, 248, 1000])
    for pfa in (0.1, 1e-3, 1e-6, 1e-12):
        classic = n * (pfa ** (-1.0 / n) - 1)
        np.testing.assert_allclose(cfar_threshold_factor(n, pfa), classic, rtol=1e-10)
    assert isinstance(cfar_threshold_factor(248, 1e-5), float)
    assert cfar_threshold_factor(n.reshape(7, 1), 1e-5).shape == (7, 1)


def test_threshold_factor_grows_as_pfa_shrinks_and_gives_pfa_for_integrated_cells():
    pfas = np.array([1e-1, 1e-2, 1e-4, 1e-6, 1e-9])
    for k in (1, 4, 8):
        alphas = np.array([cfar_threshold_factor(50, p, k) for p in pfas])
        assert np.all(np.diff(alphas) > 0)
        # X / (X + S) ~ Beta(K, N K) for Gamma(K) cells
        np.testing.assert_allclose(stats.beta.sf(alphas / (50 + alphas), k, 50 * k), pfas, rtol=1e-8)
        # Many training cells: the known-noise threshold over the mean power
        assert cfar_threshold_factor(10**6, 1e-5, k) == pytest.approx(stats.gamma.isf(1e-5, k) / k, rel=1e-4)
    # Fewer training cells, noisier estimate, larger factor
    assert cfar_threshold_factor(8, 1e-5) > cfar_threshold_factor(248, 1e-5)


def test_detections_are_sorted_and_consistent():
    power = np.zeros((64, 32))
    power[[10, 30, 50], [3, 17, 29]] = [5.0, 9.0, 7.0]
    power[40, 8] = 1e-3  # training ring of the others stays zero except for these few cells
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        det = ca_cfar_2d(power)
        empty = ca_cfar_2d(np.zeros((16, 16)), CfarConfig(training_cells=(2, 2)))
    assert isinstance(det, Detections) and len(det) == 4
    assert np.all(np.diff(det.power) <= 0)
    np.testing.assert_array_equal(det.range_bins[:3], [30, 50, 10])
    np.testing.assert_array_equal(det.doppler_bins[:3], [17, 29, 3])
    assert det.range_bins.dtype == np.int64 and det.power.dtype == np.float64
    assert np.all(np.isinf(det.snr_db))  # zero training cells: an infinite SNR, not a warning
    with pytest.raises(ValueError):
        det.power[0] = 1.0  # read-only
    assert len(empty) == 0 and empty.snr_db.shape == (0,)


@pytest.mark.parametrize(
    ("power_map", "match"),
    [
        (np.ones(64), r"shape \(n_range, n_doppler\)"),
        (np.ones((4, 4, 4)), r"shape \(n_range, n_doppler\)"),
        (-np.ones((32, 32)), "non-negative"),
        (np.where(np.eye(32) > 0, np.nan, 1.0), "finite"),
        (np.ones((32, 32)) * (1 + 1j), "real"),
    ],
)
def test_bad_power_maps(power_map, match):
    with pytest.raises(DataFormatError, match=match):
        ca_cfar_2d(power_map)


def test_bad_configurations():
    with pytest.raises(ConfigError, match="false_alarm_probability"):
        CfarConfig(false_alarm_probability=0.0)
    with pytest.raises(ConfigError, match="false_alarm_probability"):
        CfarConfig(false_alarm_probability=1.5)
    with pytest.raises(ConfigError, match="guard_cells"):
        CfarConfig(guard_cells=(-1, 2))
    with pytest.raises(ConfigError, match="training_cells"):
        CfarConfig(training_cells=(0, 0))
    with pytest.raises(ConfigError, match="training_cells"):
        CfarConfig(training_cells=(2.5, 1))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="wrap_doppler"):
        CfarConfig(wrap_doppler="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="Doppler window of 13 cells does not fit in the 8"):
        ca_cfar_2d(np.ones((32, 8)))
    with pytest.raises(ConfigError, match="n_integrated"):
        ca_cfar_2d(np.ones((32, 32)), n_integrated=0)
    with pytest.raises(ConfigError, match="n_training"):
        cfar_threshold_factor(0, 1e-3)
    with pytest.raises(ConfigError, match="false_alarm_probability"):
        cfar_threshold_factor(10, 1.0)
    with pytest.raises(RadarOdomError, match="config"):
        ca_cfar_2d(np.ones((32, 32)), config={"guard_cells": (1, 1)})  # type: ignore[arg-type]


# -- ordered-statistic CFAR ------------------------------------------------------------------

from radar_odom.dsp.cfar import os_cfar_2d, os_threshold_factor  # noqa: E402


@pytest.mark.parametrize("n_integrated", [1, 16])
def test_os_cfar_false_alarm_rate_matches_the_request(rng, n_integrated):
    """On noise only the OS-CFAR declares a share pfa of the cells (binomial 5-sigma tolerance)."""
    pfa = 1e-3
    config = CfarConfig(false_alarm_probability=pfa, local_maxima=False)
    counts = [len(os_cfar_2d(_noise_map(rng, n_integrated=n_integrated), config, n_integrated)) for _ in range(3)]
    n_cells = 3 * N_RANGE * N_DOPPLER
    assert abs(sum(counts) - pfa * n_cells) < 5 * np.sqrt(pfa * n_cells)


def test_os_threshold_factor_limits():
    # k = N with K = 1: P(X > a max_i Y_i) has no closed form, but a larger rank or pfa needs a
    # smaller factor, and integration (K = 64) narrows the noise so the factor nears 1.
    a = os_threshold_factor(248, 186, 1e-5, 1)
    assert os_threshold_factor(248, 240, 1e-5, 1) < a
    assert os_threshold_factor(248, 186, 1e-3, 1) < a
    assert 1 < os_threshold_factor(248, 186, 1e-5, 64) < 2
    # N = 1, k = 1, K = 1: P(X > a Y) = 1 / (1 + a) exactly for exponential X, Y.
    assert os_threshold_factor(1, 1, 0.01, 1) == pytest.approx(99.0, rel=1e-4)
    with pytest.raises(ConfigError, match="rank"):
        os_threshold_factor(10, 11, 1e-3)


def test_os_cfar_detects_a_target_beside_a_dense_ridge(rng):
    """A ridge of strong cells along range (a wall) fills the training ring of a weaker target
    beside it: the cell average rises above the target's threshold, the order statistic does not."""
    noise = _noise_map(rng, n_integrated=16) / 16
    ridge_doppler = 20
    noise[100:200, ridge_doppler] += 10 ** (40 / 10)  # 40 dB ridge over 100 range bins
    target = (150, ridge_doppler + 3)  # beside the ridge, inside the training ring, outside the guard box
    noise[target] += 10 ** (22 / 10)  # 22 dB target
    config = CfarConfig(false_alarm_probability=1e-5)
    ca = ca_cfar_2d(noise * 16, config, n_integrated=16)
    os_ = os_cfar_2d(noise * 16, config, n_integrated=16)
    hit = lambda det: np.any((det.range_bins == target[0]) & (det.doppler_bins == target[1]))  # noqa: E731
    assert not hit(ca) and hit(os_)
    # its SNR is referred to the noise, not to the ridge: within 1 dB of 22 dB + 1 / 16 scatter
    row = np.flatnonzero((os_.range_bins == target[0]) & (os_.doppler_bins == target[1]))[0]
    assert abs(os_.snr_db[row] - 22) < 1.5


def test_range_sidelobes_wrap_around_the_circular_range_axis():
    """Without a window, a strong near scatterer's range sidelobes reappear at the far end of
    the range axis (the fast-time DFT of complex samples is circular): with ``n_range`` they
    are dropped like any other sidelobe; measured without wrapping they are kept."""
    from radar_odom.dsp.cfar import suppress_sidelobes

    n_range, n_doppler = 256, 64
    strong = 10.0**4
    # The strong cell at range bin 3; copies in its Doppler column 4 and 6 bins away through
    # the wrap (bins 255 and 253), 30 dB below it: under the envelope 1 / (pi^2 (k - 1/2)^2).
    m = np.array([3, 255, 253])
    n = np.array([10, 10, 10])
    power = np.array([strong, strong * 1e-3, strong * 1e-3])
    det = Detections(m, n, power, np.ones(3), 10 * np.log10(power))
    kept_wrapped = suppress_sidelobes(det, n_doppler, 3.0, n_range=n_range)
    kept_flat = suppress_sidelobes(det, n_doppler, 3.0)
    assert list(kept_wrapped.range_bins) == [3]
    assert list(kept_flat.range_bins) == [3, 255, 253]
    # A copy well above the envelope is a scatterer of its own and stays.
    loud = Detections(m, n, np.array([strong, strong * 0.5, strong * 1e-3]), np.ones(3), np.zeros(3))
    assert list(suppress_sidelobes(loud, n_doppler, 3.0, n_range=n_range).range_bins) == [3, 255]
