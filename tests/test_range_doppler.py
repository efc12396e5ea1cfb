"""Range-Doppler processing: FFT identities, sub-bin peaks of simulated scatterers, phase slopes."""

import numpy as np
import pytest

from radar_odom import (
    ArrayGeometry,
    ConfigError,
    ConstantTwistMotion,
    RadarConfig,
    Scatterers,
    SimulationConfig,
    simulate_frame,
)
from radar_odom.dsp.range_doppler import (
    cells_at,
    doppler_bin_to_velocity,
    effective_carrier_hz,
    interpolate_peaks,
    range_bin_to_range,
    range_doppler_spectra,
    range_profiles,
    reference_spectrum,
    signed_doppler_bins,
)
from radar_odom.radar import SPEED_OF_LIGHT_MPS

from conftest import lone_scatterer_direction

NOISELESS = SimulationConfig(snr_db=None)
WINDOWS = ["none", "hann"]


def _random_cube(rng, shape=(4, 64, 128)):
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(np.complex64)


def _scatterers(positions):
    positions = np.atleast_2d(np.asarray(positions, dtype=float))
    return Scatterers(positions, np.ones(len(positions), dtype=complex))


def _close_relative_to_max(actual, expected, rtol=1e-4):
    """float32 FFTs: errors measured against the largest value of the spectrum."""
    assert actual.shape == expected.shape
    assert np.max(np.abs(actual - expected)) <= rtol * np.max(np.abs(expected))


# -- identities between the full 2-D spectra and the two-stage (profiles, cells) path ------------


@pytest.mark.parametrize("window", WINDOWS)
@pytest.mark.parametrize("beat_sign", [-1, 1])
@pytest.mark.parametrize(("start", "length"), [(0, None), (8, 32), (63, 1)])
def test_reference_spectrum_equals_full_spectrum(small_radar, rng, window, beat_sign, start, length):
    radar = RadarConfig(**{**small_radar.__dict__, "beat_sign": beat_sign})
    cube = _random_cube(rng)
    full = range_doppler_spectra(cube, radar, start, length, window=window)
    profiles = range_profiles(cube, radar, start, length, window=window)
    for channel in (0, 3):
        _close_relative_to_max(reference_spectrum(profiles, channel, window), full[channel])


@pytest.mark.parametrize("window", WINDOWS)
def test_cells_at_equals_full_spectrum_for_every_channel(small_radar, rng, window):
    cube = _random_cube(rng)
    start, length = 4, 48
    full = range_doppler_spectra(cube, small_radar, start, length, window=window)
    profiles = range_profiles(cube, small_radar, start, length, window=window)
    m = rng.integers(0, small_radar.n_samples, 25)
    n = rng.integers(0, length, 25)
    expected = full[:, m, n].T  # (k, n_virtual)
    _close_relative_to_max(cells_at(profiles, m, n, window), expected)
    # Signed (negative) Doppler bins and range bins beyond n_samples wrap around.
    _close_relative_to_max(cells_at(profiles, m + small_radar.n_samples, n - length, window), expected)


@pytest.mark.parametrize("window", WINDOWS)
def test_cells_at_fractional_doppler_is_the_dtft(rng, window):
    cube = _random_cube(rng, (2, 16, 32))
    radar = RadarConfig(n_samples=32, n_chirps=16, frame_period_s=1e-3)
    profiles = range_profiles(cube, radar, window=window)
    m, n = np.array([3, 17]), np.array([2.3, -4.75])
    w = (
        np.ones(16) if window == "none" else 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(16) / 16)
    )  # periodic Hann
    steer = w * np.exp(2j * np.pi * np.outer(n, np.arange(16)) / 16)  # (k, l)
    expected = np.einsum("plk,kl->kp", profiles[:, :, m], steer)
    _close_relative_to_max(cells_at(profiles, m, n, window), expected)


# -- sub-bin peaks of a lone simulated scatterer --------------------------------------------------

FRACTIONS = [(0.0, 0.0), (0.1, -0.3), (0.3, 0.45), (-0.45, 0.2), (0.25, -0.1)]


def _lone_moving_frame(radar, range_bin, doppler_bin, direction, array=None):
    """A static scatterer whose mean range over the frame sits at ``range_bin`` and whose radial
    velocity (the radar moving along the line of sight) sits at ``doppler_bin`` (signed)."""
    v_radial = doppler_bin * radar.velocity_resolution_mps()
    start_range = range_bin * radar.range_resolution_m - v_radial * radar.chirps_duration_s / 2
    motion = ConstantTwistMotion(-v_radial * direction, [0.0, 0.0, 0.0])  # range grows at v_radial
    array = array or ArrayGeometry.ura(2, 2, radar=radar)
    return simulate_frame(
        _scatterers(start_range * direction), motion, radar, array, config=NOISELESS
    ), v_radial


@pytest.mark.parametrize("window", WINDOWS)
@pytest.mark.parametrize(("range_frac", "doppler_frac"), FRACTIONS)
@pytest.mark.parametrize(("range_bin0", "doppler_bin0"), [(30, -9), (71, 14)])
def test_interpolate_peaks_recovers_range_and_velocity(
    small_radar, window, range_frac, doppler_frac, range_bin0, doppler_bin0
):
    radar = small_radar
    true_range_bin, true_doppler_bin = range_bin0 + range_frac, doppler_bin0 + doppler_frac
    frame, v_radial = _lone_moving_frame(
        radar, true_range_bin, true_doppler_bin, lone_scatterer_direction(12.0, 25.0)
    )
    power = np.sum(np.abs(range_doppler_spectra(frame.cube, radar, window=window)) ** 2, axis=0)
    m, n = np.unravel_index(np.argmax(power), power.shape)
    signed_n = signed_doppler_bins(radar.n_chirps)[n]
    profiles = range_profiles(frame.cube, radar, window=window)
    range_bins, doppler_bins, centre = interpolate_peaks(profiles, [m], [signed_n], window)
    # 0.02 bins: 1.2 cm and 0.03 m/s here; the remaining ~1e-3 bins are the effective
    # carrier (Doppler) and the array's offset from the origin (range), not the estimator.
    assert range_bins[0] == pytest.approx(true_range_bin, abs=0.02)
    assert doppler_bins[0] == pytest.approx(true_doppler_bin, abs=0.02)
    assert range_bin_to_range(range_bins, radar)[0] == pytest.approx(
        true_range_bin * radar.range_resolution_m, abs=0.02 * radar.range_resolution_m
    )
    assert doppler_bin_to_velocity(doppler_bins, radar, radar.n_chirps)[0] == pytest.approx(
        v_radial, abs=0.02 * radar.velocity_resolution_mps()
    )
    # The centre values are the cell's own spectrum values.
    _close_relative_to_max(centre, range_doppler_spectra(frame.cube, radar, window=window)[:, m, n][None])


@pytest.mark.parametrize("window", WINDOWS)
def test_interpolate_peaks_unshifted_index_and_many_cells(small_radar, window):
    # Two scatterers at the same range (so sharing range rows) with different radial
    # velocities, and a third elsewhere; cells given with unshifted Doppler indices.
    radar = small_radar
    directions = np.array(
        [
            lone_scatterer_direction(0.0, 0.0),
            lone_scatterer_direction(70.0, 0.0),
            lone_scatterer_direction(-20.0, 30.0),
        ]
    )
    velocity = np.array([-12.0, 0.0, 0.0])  # the radar backs away: radial velocities 12 cos(angle) > 0
    ranges_m = np.array([20.2, 20.2, 33.0])
    v_radial = -directions @ velocity
    start = ranges_m - v_radial * radar.chirps_duration_s / 2
    frame = simulate_frame(
        _scatterers(start[:, None] * directions),
        ConstantTwistMotion(velocity, [0, 0, 0]),
        radar,
        ArrayGeometry.ura(2, 2, radar=radar),
        config=NOISELESS,
    )
    true_range = ranges_m / radar.range_resolution_m
    true_doppler = v_radial / radar.velocity_resolution_mps()
    m = np.rint(true_range).astype(int)
    n = np.rint(true_doppler).astype(int) % radar.n_chirps  # unshifted
    profiles = range_profiles(frame.cube, radar, window=window)
    range_bins, doppler_bins, _ = interpolate_peaks(profiles, m, n, window)
    np.testing.assert_allclose(range_bins, true_range, atol=0.02)
    np.testing.assert_allclose(doppler_bins, true_doppler % radar.n_chirps, atol=0.02)
    # Cell by cell gives the same answer as all at once.
    for k in range(3):
        single = interpolate_peaks(profiles, m[k : k + 1], n[k : k + 1], window)
        assert single[0][0] == pytest.approx(range_bins[k], abs=1e-9)
        assert single[1][0] == pytest.approx(doppler_bins[k], abs=1e-9)


# -- the effective carrier: the phase slope of a cell against range ------------------------------


@pytest.mark.parametrize("window", WINDOWS)
@pytest.mark.parametrize("beat_sign", [-1, 1])
@pytest.mark.parametrize("range_m", [5.3, 20.0, 47.77])
def test_cell_phase_turns_at_the_effective_carrier(window, beat_sign, range_m):
    radar = RadarConfig(n_samples=128, n_chirps=8, frame_period_s=1e-3, beat_sign=beat_sign)
    array = ArrayGeometry.from_virtual([[0.0, 0.0, 0.0]])  # one channel at the origin: path 2R
    u = lone_scatterer_direction(12.0, 25.0)
    d_range = 1e-4  # 0.1 mm: 0.32 rad of carrier phase, 2e-4 range bins
    still = ConstantTwistMotion([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    cells = []
    for r in (range_m, range_m + d_range):
        frame = simulate_frame(_scatterers(r * u), still, radar, array, config=NOISELESS)
        cells.append(range_doppler_spectra(frame.cube, radar, window=window)[0, :, 0])
    m = int(np.argmax(np.abs(cells[0])))
    measured = np.angle(cells[1][m] / cells[0][m])
    f_eff = effective_carrier_hz(radar, range_m + d_range / 2, window)
    expected = -4 * np.pi * f_eff * d_range / SPEED_OF_LIGHT_MPS  # phase falls as the range grows
    with_carrier = -4 * np.pi * radar.carrier_hz * d_range / SPEED_OF_LIGHT_MPS
    # f_eff and the carrier differ by 3e-5 to 3e-4 relative here; float32 phases resolve ~3e-7.
    assert measured == pytest.approx(expected, rel=5e-6)
    assert abs(measured / with_carrier - 1) > 2e-5


@pytest.mark.parametrize("window", WINDOWS)
def test_effective_carrier_formula(small_radar, window):
    radar = small_radar
    ranges = np.array([0.0, 5.0, 20.0, 70.0])
    tau = 2 * ranges / SPEED_OF_LIGHT_MPS
    f_eff = effective_carrier_hz(radar, ranges, window)
    # The window's centre is half a sample before the middle of the chirp without a window
    # (samples 0..N-1), at the middle with a periodic one; the residual video phase adds -mu tau.
    half_sample = radar.slope_hz_per_s / (2 * radar.sample_rate_hz) if window == "none" else 0.0
    np.testing.assert_allclose(
        f_eff - radar.carrier_hz, -half_sample - radar.slope_hz_per_s * tau, rtol=1e-9, atol=1e-3
    )
    # Table I: mu tau is 8.3 MHz at 20 m.
    table_i = RadarConfig()
    shift = table_i.carrier_hz - effective_carrier_hz(table_i, 20.0, "hann")
    assert shift == pytest.approx(8.34e6, rel=1e-3)
    assert np.shape(effective_carrier_hz(radar, 3.0)) == ()


# -- bins, conversions and bad arguments ----------------------------------------------------------


@pytest.mark.parametrize(
    ("length", "expected"),
    [(1, [0]), (2, [0, -1]), (5, [0, 1, 2, -2, -1]), (8, [0, 1, 2, 3, -4, -3, -2, -1])],
)
def test_signed_doppler_bins(length, expected):
    np.testing.assert_array_equal(signed_doppler_bins(length), expected)
    # Consistent with numpy's FFT frequency ordering.
    np.testing.assert_array_equal(signed_doppler_bins(length), np.rint(np.fft.fftfreq(length) * length))


def test_bin_conversions(small_radar):
    radar = small_radar
    bins = np.array([-3.5, 0.0, 2.25])
    np.testing.assert_allclose(
        doppler_bin_to_velocity(bins, radar, 32),
        bins * radar.wavelength_m / (2 * 32 * radar.pri_s),
        rtol=1e-12,
    )
    np.testing.assert_allclose(
        range_bin_to_range(bins, radar), bins * SPEED_OF_LIGHT_MPS / (2 * radar.bandwidth_hz), rtol=1e-12
    )
    assert doppler_bin_to_velocity(radar.n_chirps / 2, radar, radar.n_chirps) == pytest.approx(
        radar.max_radial_velocity_mps
    )
    with pytest.raises(ConfigError, match="n_chirps must be a positive integer, got 0"):
        doppler_bin_to_velocity(bins, radar, 0)


@pytest.mark.parametrize("function", [range_doppler_spectra, range_profiles])
@pytest.mark.parametrize(("start", "length"), [(60, 10), (0, 65), (-1, 4), (3, 0)])
def test_bad_chirp_groups_raise(small_radar, function, start, length):
    cube = np.zeros((2, small_radar.n_chirps, small_radar.n_samples), dtype=np.complex64)
    with pytest.raises(ConfigError, match=rf"start={start}, length={length} does not fit in the 64 chirps"):
        function(cube, small_radar, start, length)


@pytest.mark.parametrize("function", [range_doppler_spectra, range_profiles])
def test_bad_cube_and_window_raise(small_radar, function):
    with pytest.raises(
        ConfigError, match=r"cube must have shape \(n_virtual, n_chirps, n_samples\), got \(64, 128\)"
    ):
        function(np.zeros((64, 128), dtype=np.complex64), small_radar)
    cube = np.zeros((1, small_radar.n_chirps, small_radar.n_samples), dtype=np.complex64)
    with pytest.raises(
        ConfigError, match="window must be one of none, hann, hamming, blackman, got 'kaiser'"
    ):
        function(cube, small_radar, window="kaiser")


def test_range_doppler_spectra_rejects_fractional_groups(small_radar):
    cube = np.zeros((1, small_radar.n_chirps, small_radar.n_samples), dtype=np.complex64)
    with pytest.raises(ConfigError, match="start and length must be integers, got 2.0, 4"):
        range_doppler_spectra(cube, small_radar, 2.0, 4)  # type: ignore[arg-type]


def test_range_profiles_rejects_fractional_groups(small_radar):
    cube = np.zeros((1, small_radar.n_chirps, small_radar.n_samples), dtype=np.complex64)
    with pytest.raises(ConfigError, match="start and length must be integers"):
        range_profiles(cube, small_radar, 2.0, 4)  # type: ignore[arg-type]


def test_spectra_do_not_modify_the_cube(small_radar, rng):
    cube = _random_cube(rng, (2, small_radar.n_chirps, small_radar.n_samples))
    before = cube.copy()
    range_doppler_spectra(cube, small_radar, window="hann")
    profiles = range_profiles(cube, small_radar, window="hann")
    profiles_before = profiles.copy()
    cells_at(profiles, [1, 2], [3, 4], "hann")
    interpolate_peaks(profiles, [1, 2], [3, 4], "hann")
    reference_spectrum(profiles, 1, "hann")
    np.testing.assert_array_equal(cube, before)
    np.testing.assert_array_equal(profiles, profiles_before)
    # A complex64 cube with beat sign -1 and no window takes the path where the FFT may
    # overwrite its input: it must still be a copy.
    range_profiles(cube, small_radar)
    np.testing.assert_array_equal(cube, before)


@pytest.mark.parametrize("window", ["none", "hann"])
def test_values_at_frequency_follow_the_tone_between_groups(small_radar, window):
    """A lone tone measured on a long group: each short group's value at the tone's own
    frequency advances in phase by exactly 2 pi f T (u1 - u0) (noiseless, any sub-bin
    frequency), and the sub-bin range bin is the same as the long group's."""
    from radar_odom.dsp.range_doppler import values_at_frequency

    radar = small_radar
    frame, v_radial = _lone_moving_frame(radar, 30.3, -9.37, lone_scatterer_direction(12.0, 25.0))
    long_profiles = range_profiles(frame.cube, radar, window=window)
    power = np.sum(np.abs(range_doppler_spectra(frame.cube, radar, window=window)) ** 2, axis=0)
    m, n = np.unravel_index(np.argmax(power), power.shape)
    rb, db, _ = interpolate_peaks(long_profiles, [m], [signed_doppler_bins(radar.n_chirps)[n]], window)
    length, starts = 16, (0, 48)
    groups = [range_profiles(frame.cube, radar, s, length, window) for s in starts]
    at = [values_at_frequency(g, [m], db * length / radar.n_chirps, window) for g in groups]
    step = np.angle(np.sum(at[1][1] * np.conj(at[0][1])))
    # The tone's own phase advance over 48 chirps, from its Doppler frequency f = 2 v / lambda
    # at the effective carrier of its range bin (range shrinks: beat sign convention of (M11)).
    lam = SPEED_OF_LIGHT_MPS / effective_carrier_hz(radar, rb * radar.range_resolution_m, window)[0]
    expected = np.angle(np.exp(-4j * np.pi * v_radial * radar.pri_s * 48 / lam))
    assert np.angle(np.exp(1j * (step - expected))) == pytest.approx(0.0, abs=0.02)
    for r, _ in at:
        assert r[0] == pytest.approx(rb[0], abs=0.05)


@pytest.mark.parametrize("window", ["none", "hann", "hamming", "blackman"])
def test_window_response_is_the_windowed_sum(window):
    """The closed form of |W(delta)| / W(0) (shifted Dirichlet kernels) equals the direct sum
    of the periodic window's samples, at and between the bins, to rounding."""
    import scipy.signal

    from radar_odom.dsp.range_doppler import window_response

    n = 512
    w = np.ones(n) if window == "none" else scipy.signal.get_window(window, n, fftbins=True)
    delta = np.array([0.0, 0.1, -0.37, 0.5, 0.83, 1.0, -2.3, 7.5])
    direct = np.abs(np.exp(2j * np.pi * np.outer(delta, np.arange(n)) / n) @ w) / w.sum()
    assert np.allclose(window_response(window, n, delta), direct, rtol=0, atol=1e-12)


def test_migration_weights_make_a_migrating_tone_even():
    """Eq. (M75) on a synthetic group: a tone whose amplitude at its range bin is that of a
    scatterer migrating through the bin, ``|W(delta + s (l - l_c))|``, evaluated off its own
    Doppler frequency. With the migration weights the windowed, weighted amplitude is even about
    the group's centre, so the value's phase is exactly that of the centre; without them, or
    with the rate's sign wrong, it is not."""
    from radar_odom.dsp.range_doppler import values_at_frequency, window_response

    n_samples, length, m = 512, 64, 10
    delta, rate, f0 = 0.3, 0.004, 5.2  # bins at the centre, bins per chirp, Doppler bin
    centred = np.arange(length) - length / 2  # the periodic Hann window's centre
    tone = window_response("hann", n_samples, delta + rate * centred) * np.exp(-2j * np.pi * f0 * np.arange(length) / length)
    profiles = np.zeros((2, length, n_samples), dtype=np.complex64)
    profiles[:, :, m] = tone
    n = np.array([f0 + 0.4])

    def phase_error(migration):
        _, z = values_at_frequency(profiles, np.array([m]), n, "hann", migration)
        centre_phase = 2 * np.pi * (n[0] - f0) * (length / 2) / length
        return abs(np.angle(z[0, 0] * np.exp(-1j * centre_phase)))

    assert phase_error((np.array([delta]), np.array([rate]))) < 1e-5
    assert phase_error(None) > 1e-3
    assert phase_error((np.array([delta]), np.array([-rate]))) > 1e-3
