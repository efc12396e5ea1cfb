"""Range-Doppler spectra of chirp groups (paper Eq. 13).

A group is ``length`` consecutive chirps starting at chirp ``start``. Its slow-time DFT runs
over the group's own local chirp index, so the phase of a cell at the same bin in two groups
differs by ``2 pi f_d T (u1 - u0)`` (Eq. 25). The transforms are arranged so that, whatever
the radar's beat sign, range bin ``m`` holds ranges near ``m * range_resolution`` and Doppler
bin ``n`` (signed, see :func:`doppler_bin_to_velocity`) radial velocities near
``n * lambda / (2 N T)``, positive when the range grows, and the across-element phase of a
cell is ``+(2 pi / lambda) u . p`` as in Eq. 7. No window is applied by default, as in the paper.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError
from radar_odom.radar import RadarConfig

__all__ = [
    "range_doppler_spectra",
    "range_profiles",
    "reference_spectrum",
    "cells_at",
    "interpolate_peaks",
    "values_at_frequency",
    "window_response",
    "effective_carrier_hz",
    "signed_doppler_bins",
    "doppler_bin_to_velocity",
    "range_bin_to_range",
]

WindowName = Literal["none", "hann", "hamming", "blackman"]


def _window(name: WindowName, n: int) -> NDArray[np.float64] | None:
    """Periodic (DFT-even) window of length n, None for no window."""
    if name == "none":
        return None
    if name not in ("hann", "hamming", "blackman"):
        raise ConfigError(f"window must be one of none, hann, hamming, blackman, got {name!r}")
    import scipy.signal

    return scipy.signal.get_window(name, n, fftbins=True)


def range_doppler_spectra(
    cube: ArrayLike,
    radar: RadarConfig,
    start: int = 0,
    length: int | None = None,
    window: WindowName = "none",
) -> NDArray[np.complex64]:
    """Range-Doppler spectra of one chirp group for every channel.

    Parameters
    ----------
    cube : (n_virtual, n_chirps, n_samples) complex array
        Raw frame.
    radar : RadarConfig
        Gives the beat sign.
    start : int
        First chirp of the group (u in the paper).
    length : int, optional
        Chirps in the group (N_l); default all chirps from ``start``.
    window : {"none", "hann", "hamming", "blackman"}
        Window applied in both fast and slow time (default none, as the paper).

    Returns
    -------
    (n_virtual, n_samples, length) complex64 array
        ``Z[p, m, n]``: channel p, range bin m, Doppler bin n (unshifted: bins at or above
        ``length / 2`` are negative velocities).

    Raises
    ------
    ConfigError
        If the cube is not 3-D, the group does not fit in its chirps, or ``window`` is unknown.

    Notes
    -----
    With the Eq. 11 convention (beat sign -1) the spectrum is
    ``Z[m, n] = sum_l sum_b z[l, b] exp(+j 2 pi (n l / N_l + m b / N_b))``, the unnormalised
    inverse DFT, which puts a scatterer's tone ``exp(-j 2 pi (f_d T l + mu gamma b / fs))`` at
    ``m = mu gamma N_b / fs``, ``n = f_d T N_l`` and keeps its phase ``alpha exp(j phi_ij)``.
    Conjugate-convention data (beat sign +1) is conjugated first.
    """
    data = np.asarray(cube)
    if data.ndim != 3:
        raise ConfigError(f"cube must have shape (n_virtual, n_chirps, n_samples), got {data.shape}")
    n_chirps = data.shape[1]
    length = n_chirps - start if length is None else length
    if not (isinstance(start, (int, np.integer)) and isinstance(length, (int, np.integer))):
        raise ConfigError(f"start and length must be integers, got {start!r}, {length!r}")
    if start < 0 or length < 1 or start + length > n_chirps:
        raise ConfigError(
            f"chirp group start={start}, length={length} does not fit in the {n_chirps} chirps of the cube"
        )
    group = data[:, start : start + length, :]
    if radar.beat_sign == 1:
        group = np.conj(group)
    w_fast = _window(window, data.shape[2])
    w_slow = _window(window, length)
    if w_fast is not None and w_slow is not None:
        group = group * np.outer(w_slow, w_fast)[None]
    spec = np.fft.ifft2(group, axes=(1, 2)) * (length * data.shape[2])
    return np.ascontiguousarray(np.swapaxes(spec, 1, 2)).astype(np.complex64, copy=False)


def signed_doppler_bins(length: int) -> NDArray[np.int64]:
    """Signed Doppler bin of each unshifted index: 0..N/2-1, then -N/2..-1.

    Parameters
    ----------
    length : int
        DFT length N (chirps in the group).

    Returns
    -------
    (length,) int array
        Signed bin of unshifted index i: ``i`` for ``i < (N + 1) // 2``, else ``i - N``
        (for odd N the positive side holds one bin more).
    """
    idx = np.arange(length)
    return np.where(idx < (length + 1) // 2, idx, idx - length)


def doppler_bin_to_velocity(bins: ArrayLike, radar: RadarConfig, length: int) -> NDArray[np.float64]:
    """Radial velocity [m/s] of (fractional, signed) Doppler bins of a ``length``-chirp group.

    Parameters
    ----------
    bins : float or array, any shape
        Signed Doppler bins (see :func:`signed_doppler_bins`), integer or fractional.
    radar : RadarConfig
        Gives the wavelength and PRI.
    length : int
        Chirps in the group (the slow-time DFT length N).

    Returns
    -------
    float array, shape of ``bins``
        ``bins * lambda / (2 N T)`` [m/s], positive when the range grows.

    Raises
    ------
    ConfigError
        If ``length`` is not a positive integer.
    """
    return np.asarray(bins, dtype=np.float64) * radar.velocity_resolution_mps(int(length))


def range_bin_to_range(bins: ArrayLike, radar: RadarConfig) -> NDArray[np.float64]:
    """Range [m] of (fractional) range bins.

    Parameters
    ----------
    bins : float or array, any shape
        Range bins, integer or fractional.
    radar : RadarConfig
        Gives the range resolution c / (2 B).

    Returns
    -------
    float array, shape of ``bins``
        ``bins * c / (2 B)`` [m].
    """
    return np.asarray(bins, dtype=np.float64) * radar.range_resolution_m


def range_profiles(
    cube: ArrayLike, radar: RadarConfig, start: int = 0, length: int | None = None, window: WindowName = "none"
) -> NDArray[np.complex64]:
    """Fast-time transform of one chirp group for every channel.

    The first half of :func:`range_doppler_spectra`: with it, the spectra at a few cells
    cost a slow-time DFT each (:func:`cells_at`) instead of a 2-D FFT per channel.

    Parameters
    ----------
    cube : (n_virtual, n_chirps, n_samples) complex array
        Raw frame.
    radar : RadarConfig
        Gives the beat sign.
    start : int
        First chirp of the group (u in the paper).
    length : int, optional
        Chirps in the group (N_l); default all chirps from ``start``.
    window : {"none", "hann", "hamming", "blackman"}
        Fast-time window (the slow-time one is applied by :func:`cells_at`,
        :func:`reference_spectrum` or :func:`interpolate_peaks`).

    Returns
    -------
    (n_virtual, length, n_samples) complex64 array
        ``sum_b z[p, l, b] exp(+j 2 pi m b / N_b)`` for range bin m (beat sign -1;
        conjugate-convention data is conjugated first).

    Raises
    ------
    ConfigError
        If the cube is not 3-D, the group does not fit in its chirps, or ``window`` is unknown.
    """
    import scipy.fft

    data = np.asarray(cube)
    if data.ndim != 3:
        raise ConfigError(f"cube must have shape (n_virtual, n_chirps, n_samples), got {data.shape}")
    length = data.shape[1] - start if length is None else length
    if not (isinstance(start, (int, np.integer)) and isinstance(length, (int, np.integer))):
        raise ConfigError(f"start and length must be integers, got {start!r}, {length!r}")
    if start < 0 or length < 1 or start + length > data.shape[1]:
        raise ConfigError(
            f"chirp group start={start}, length={length} does not fit in the {data.shape[1]} chirps of the cube"
        )
    group = data[:, start : start + length, :]
    owned = False  # whether `group` is a temporary that the FFT may overwrite
    if radar.beat_sign == 1:
        group, owned = np.conj(group), True
    if group.dtype != np.complex64:
        group, owned = group.astype(np.complex64), True
    w = _window(window, data.shape[2])
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite samples are the caller's to check
        if w is not None:
            group, owned = group * w.astype(np.float32), True
        return scipy.fft.ifft(group, axis=2, norm="forward", overwrite_x=owned)


def reference_spectrum(
    profiles: NDArray[np.complexfloating], channel: int = 0, window: WindowName = "none"
) -> NDArray[np.complex64]:
    """(n_samples, length) range-Doppler spectrum of one channel from its range profiles.

    Parameters
    ----------
    profiles : (n_virtual, length, n_samples) complex array
        From :func:`range_profiles`.
    channel : int
        Virtual channel (index into the first axis); 0 is the reference element (0, 0).
    window : {"none", "hann", "hamming", "blackman"}
        Slow-time window.

    Returns
    -------
    (n_samples, length) complex array
        ``Z[m, n]`` of that channel (Eq. 13), range bin m, unshifted Doppler bin n, as one
        channel of :func:`range_doppler_spectra`.

    Raises
    ------
    ConfigError
        If ``window`` is unknown.
    """
    import scipy.fft

    data = profiles[channel]
    w = _window(window, data.shape[0])
    if w is not None:
        data = data * w[:, None].astype(np.float32)
    return scipy.fft.ifft(data, axis=0, norm="forward").T


def cells_at(
    profiles: NDArray[np.complexfloating],
    range_bins: ArrayLike,
    doppler_bins: ArrayLike,
    window: WindowName = "none",
    curvature: ArrayLike | None = None,
    migration: tuple[ArrayLike, ArrayLike] | None = None,
) -> NDArray[np.complex64]:
    """Range-Doppler values of every channel at given cells (k, n_virtual).

    With ``curvature`` each cell's slow-time phase is first freed of a quadratic term
    ``-c_k (l - l_c)^2`` about the group's centre l_c (a scatterer whose radial velocity changes
    during the group; docs/method.md, Eq. (M74)). With ``migration`` each chirp is weighted by
    the mirror image of the amplitude the scatterer's range migration gives it in its range bin,
    ``|W(delta_k - s_k (l - l_w))|`` about the slow-time window's centre l_w (N / 2 for a
    periodic window, (N - 1) / 2 without one; W the fast-time window's response, the same window as the
    slow-time one: ``range_profiles`` must have used ``window``), scaled to a mean of 1 over the
    group, so that the product of the two is even about the group's centre (docs/method.md,
    Eq. (M75)).

    Parameters
    ----------
    profiles : (n_virtual, length, n_samples) complex array
        From :func:`range_profiles`.
    range_bins : (k,) int array
        Range bins, wrapped modulo n_samples.
    doppler_bins : (k,) float array
        Doppler bins (integer or fractional), on the group's local chirp index.
    window : str
        Slow-time window (the fast-time one is applied in :func:`range_profiles`).
    curvature : (k,) float array, optional
        Quadratic slow-time phase to remove from each cell [rad per chirp^2]; None: none.
    migration : ((k,) float array, (k,) float array), optional
        Each cell's scatterer's offset from its range bin at the group's centre, ``delta_k``
        [bins; within 1/2 on the group the sub-bin range was measured on, further on others],
        and its range rate ``s_k`` [bins per chirp]; None: none.

    Returns
    -------
    (k, n_virtual) complex64 array
        ``sum_l w_l profiles[p, l, m_k] exp(+j 2 pi n_k l / length)`` (Eq. 13 at the cell),
        times ``exp(+j c_k (l - (length - 1) / 2)^2)`` inside the sum with ``curvature`` and
        the migration weight above with ``migration``.
    """
    steer = _steering(profiles.shape[1], doppler_bins, window, curvature)
    if migration is not None:
        weights = _migration_weights(profiles.shape[1], profiles.shape[2], window, *migration)
        steer = (steer * weights).astype(np.complex64)
    return _at_steering(profiles, range_bins, steer)


def window_response(window: WindowName, n: int, offsets: ArrayLike) -> NDArray[np.float64]:
    """Magnitude of the periodic window's transform at offsets from a tone, ``|W(delta)|`` (same
    shape as ``offsets``), relative to ``W(0)``.

    ``W(delta) = sum_b w_b exp(+j 2 pi delta b / n)``: for the rectangular window the Dirichlet
    kernel ``D(delta) = (1 - e^{j 2 pi delta}) / (1 - e^{j 2 pi delta / n})`` (n at delta = 0);
    a periodic cosine-sum window ``w_b = sum_i (-1)^i a_i cos(2 pi i b / n)`` is the same sum of
    shifted kernels, ``sum_i (-1)^i (a_i / 2) (D(delta + i) + D(delta - i))`` (``a_0`` once).

    Parameters
    ----------
    window : {"none", "hann", "hamming", "blackman"}
        The window.
    n : int
        Its length (samples).
    offsets : array
        Offsets ``delta`` [bins].

    Returns
    -------
    array
        ``|W(delta)| / W(0)``.
    """
    coefficients = {"none": (1.0,), "hann": (0.5, 0.5), "hamming": (0.54, 0.46), "blackman": (0.42, 0.5, 0.08)}
    if window not in coefficients:
        raise ConfigError(f"window must be one of none, hann, hamming, blackman, got {window!r}")
    d = np.asarray(offsets, dtype=np.float64)

    def dirichlet(x: NDArray[np.float64]) -> NDArray[np.complex128]:
        den = 1 - np.exp(2j * np.pi * x / n)
        near = np.abs(np.sin(np.pi * x / n)) < 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            out = (1 - np.exp(2j * np.pi * x)) / np.where(near, 1.0, den)
        return np.where(near, complex(n), out)

    total = np.zeros(d.shape, dtype=np.complex128)
    for i, a in enumerate(coefficients[window]):
        total += a * dirichlet(d) if i == 0 else (-1) ** i * (a / 2) * (dirichlet(d + i) + dirichlet(d - i))
    return np.abs(total) / (coefficients[window][0] * n)


def _window_centre(window: WindowName, n: int) -> float:
    """Sample about which a periodic window of length n is symmetric, n / 2 ((n - 1) / 2 without
    one): the time a windowed transform's sub-bin frequency and phase refer to."""
    return (n - 1) / 2 if window == "none" else n / 2


def _migration_weights(
    length: int, n_samples: int, window: WindowName, offset: ArrayLike, rate: ArrayLike
) -> NDArray[np.float64]:
    """(k, length) slow-time weights of Eq. (M75): ``|W(delta_k - s_k (l - l_c))|``, each row
    scaled to a mean of 1 (a row that is zero throughout, a scatterer on a null of W at every
    chirp, is left at 1). Only their shape matters: a cell's phases and directions do not
    depend on a positive factor common to its channels."""
    delta = np.asarray(offset, dtype=np.float64)[:, None]
    s = np.asarray(rate, dtype=np.float64)[:, None]
    centred = (np.arange(length) - _window_centre(window, length))[None]
    weights = window_response(window, n_samples, delta - s * centred)
    scale = weights.mean(axis=1, keepdims=True)
    ok = np.isfinite(scale) & (scale > 0)
    return np.where(ok, weights / np.where(ok, scale, 1.0), 1.0)


def _steering(
    length: int, doppler_bins: ArrayLike, window: WindowName, curvature: ArrayLike | None = None
) -> NDArray[np.complex64]:
    """(k, l) windowed slow-time DFT rows ``w_l exp(+j 2 pi n_k l / length)``, times
    ``exp(+j c_k (l - (length - 1) / 2)^2)`` with ``curvature`` c_k [rad per chirp^2]."""
    n = np.asarray(doppler_bins, dtype=np.float64)
    steer = np.exp(2j * np.pi * np.outer(n, np.arange(length)) / length)  # (k, l)
    if curvature is not None:
        centred = (np.arange(length) - (length - 1) / 2) ** 2
        steer = steer * np.exp(1j * np.outer(np.asarray(curvature, dtype=np.float64), centred))
    w = _window(window, length)
    if w is not None:
        steer = steer * w
    return steer.astype(np.complex64)


def _at_steering(
    profiles: NDArray[np.complexfloating], range_bins: ArrayLike, steer: NDArray[np.complex64]
) -> NDArray[np.complex64]:
    """(k, n_virtual) values of the cells' range bins (wrapped) under the steering rows."""
    m = np.asarray(range_bins, dtype=np.int64) % profiles.shape[2]
    gathered = profiles[:, :, m]  # (n_v, l, k)
    return np.einsum("plk,kl->kp", gathered, steer, optimize=True)


def interpolate_peaks(
    profiles: NDArray[np.complexfloating],
    range_bins: ArrayLike,
    doppler_bins: ArrayLike,
    window: WindowName = "none",
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.complex64]]:
    """Sub-bin peak positions of detected cells from their neighbours, over all channels.

    For each axis the estimate is a three-bin estimator combined coherently over the
    channels, clipped to [-0.5, 0.5]. Rectangular window (none): Jacobsen's estimator with
    Candan's (2011) bias correction,
    ``delta = tan(pi/N)/(pi/N) Re(sum_p conj(X0)(X-1 - X+1)) / Re(sum_p conj(X0)(2 X0 - X-1 - X+1))``.
    Hann: ``delta = 2 Re(sum_p conj(X0)(X-1 - X+1)) / Re(sum_p conj(X0)(2 X0 - X-1 - X+1))``
    (exact for a periodic Hann window and one tone). Other windows: a parabola through the
    log magnitudes.

    Parameters
    ----------
    profiles : (n_virtual, length, n_samples) complex array
        From :func:`range_profiles` (with its fast-time window).
    range_bins : (k,) int array
        Range bins of the detected cells.
    doppler_bins : (k,) int array
        Doppler bins of the detected cells, unshifted (wrapped modulo ``length``).
    window : {"none", "hann", "hamming", "blackman"}
        The window used in both fast and slow time; it selects the estimator.

    Returns
    -------
    range_bins, doppler_bins : (k,) float arrays
        Interpolated (fractional) bins; Doppler on the unshifted index of the input (integer
        detections), so it may be outside [0, length) by half a bin.
    centre : (k, n_virtual) complex64 array
        The cells' own values.
    """
    import scipy.fft

    n_v, length, n_b = profiles.shape
    m = np.asarray(range_bins, dtype=np.int64)
    n = np.asarray(doppler_bins, dtype=np.int64) % length
    # One slow-time FFT over the range bins that the cells and their neighbours need.
    bins, where = np.unique(np.concatenate([m - 1, m, m + 1]) % n_b, return_inverse=True)
    gathered = np.ascontiguousarray(np.swapaxes(profiles[:, :, bins], 1, 2))  # (n_v, n_bins, l)
    w = _window(window, length)
    if w is not None:
        gathered *= w.astype(np.float32)
    spectra = scipy.fft.ifft(gathered, axis=2, norm="forward", overwrite_x=True)  # (n_v, n_bins, l)
    k = m.size
    r_minus, r_centre, r_plus = where[:k], where[k : 2 * k], where[2 * k :]

    def at(rows: NDArray[np.intp], dopplers: NDArray[np.int64]) -> NDArray[np.complex64]:
        return spectra[:, rows, dopplers % length].T  # (k, n_v)

    x0 = at(r_centre, n)
    r_minus, r_plus = at(r_minus, n), at(r_plus, n)
    d_minus, d_plus = at(r_centre, n - 1), at(r_centre, n + 1)

    return m + _sub_bin_offset(x0, r_minus, r_plus, n_b, window), np.asarray(
        doppler_bins, dtype=np.float64
    ) + _sub_bin_offset(x0, d_minus, d_plus, length, window), np.ascontiguousarray(x0)


def _sub_bin_offset(
    x0: NDArray[np.complexfloating], minus: NDArray[np.complexfloating], plus: NDArray[np.complexfloating],
    size: int, window: WindowName,
) -> NDArray[np.float64]:
    """Sub-bin offset of a peak from its value and its two neighbours along one axis (k, n_v)
    each, combined over the channels: Jacobsen with Candan's correction without a window, the
    exact two-neighbour formula under a periodic Hann window, a Gaussian fit otherwise; in
    [-1/2, 1/2] (docs/method.md, Eq. (M20))."""
    with np.errstate(divide="ignore", invalid="ignore"):
        if window == "none":
            num = np.real(np.sum(np.conj(x0) * (minus - plus), axis=1))
            den = np.real(np.sum(np.conj(x0) * (2 * x0 - minus - plus), axis=1))
            delta = np.where(den != 0, num / den, 0.0) * (np.tan(np.pi / size) / (np.pi / size))
        elif window == "hann":
            num = 2 * np.real(np.sum(np.conj(x0) * (minus - plus), axis=1))
            den = np.real(np.sum(np.conj(x0) * (2 * x0 - minus - plus), axis=1))
            delta = np.where(den != 0, num / den, 0.0)
        else:
            lm, l0, lp = (np.log(np.sum(np.abs(v) ** 2, axis=1) + 1e-300) for v in (minus, x0, plus))
            den = lm - 2 * l0 + lp
            delta = np.where(den != 0, 0.5 * (lm - lp) / den, 0.0)
    return np.clip(np.nan_to_num(delta), -0.5, 0.5)


def values_at_frequency(
    profiles: NDArray[np.complexfloating],
    range_bins: ArrayLike,
    doppler_bins: ArrayLike,
    window: WindowName = "none",
    migration: tuple[ArrayLike, ArrayLike] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.complex64]]:
    """Cells' values at given (fractional) Doppler bins and their sub-bin range bins.

    The slow-time transform of :func:`cells_at` evaluated at each cell's own frequency (a
    Doppler bin measured on a longer group, rescaled to this group's length), so that a
    group's value follows the scatterer the long group resolved, not the bin grid of the
    short one; the range bin is refined from the neighbouring range bins at the same
    frequency as in :func:`interpolate_peaks`.

    Parameters
    ----------
    profiles : (n_virtual, length, n_samples) complex array
        From :func:`range_profiles`.
    range_bins : (k,) int array
        Range bins of the cells.
    doppler_bins : (k,) float array
        Doppler bins on this group's local chirp index (any real value).
    window : str
        Slow-time window of the group.
    migration : ((k,) float array, (k,) float array), optional
        Range offsets at this group's centre [bins] and range rates [bins per chirp]: the
        values (not the sub-bin ranges) with the migration weights of :func:`cells_at`.

    Returns
    -------
    range_bins : (k,) float array
        Sub-bin range bins.
    values : (k, n_virtual) complex64 array
        The cells' values at their integer range bin and given Doppler bin.
    """
    m = np.asarray(range_bins, dtype=np.int64)
    steer = _steering(profiles.shape[1], doppler_bins, window)  # the same rows for the three range bins
    x0, minus, plus = (_at_steering(profiles, bins, steer) for bins in (m, m - 1, m + 1))
    sub_bin = m + _sub_bin_offset(x0, minus, plus, profiles.shape[2], window)
    if migration is not None:
        weights = _migration_weights(profiles.shape[1], profiles.shape[2], window, *migration)
        x0 = _at_steering(profiles, m, (steer * weights).astype(np.complex64))
    return sub_bin, x0


def effective_carrier_hz(radar: RadarConfig, range_m: ArrayLike, window: WindowName = "none") -> NDArray[np.float64]:
    """Frequency whose wavelength scales the across-element and slow-time phases of a cell.

    The dechirped phase of a path with delay tau is ``-2 pi (f_start tau - mu tau^2 / 2)``
    plus the fast-time tone (Eq. 11 with the residual video phase). At a fixed range bin,
    the phase responds to a change of tau at the rate ``2 pi (f_start + mu t_c - mu tau)``:
    ``t_c`` is the centre of the fast-time window, ``(N - 1) / (2 fs)`` without a window and
    ``N / (2 fs)`` for a periodic window; ``mu tau`` is the residual video phase's share,
    8.3 MHz at 20 m for Table I, which scales the measured sines of angles and radial
    velocities by ``1 - 1.1e-4`` if ignored.

    Parameters
    ----------
    radar : RadarConfig
        Gives the start frequency, slope, sampling rate and samples per chirp.
    range_m : array
        Ranges of the cells [m].
    window : str
        The fast-time window used ("none" or any periodic window).

    Returns
    -------
    array
        Effective carrier [Hz], same shape as ``range_m``.
    """
    from radar_odom.radar import SPEED_OF_LIGHT_MPS

    n = radar.n_samples
    centre = (n - 1) / 2 if window == "none" else n / 2
    tau = 2 * np.asarray(range_m, dtype=np.float64) / SPEED_OF_LIGHT_MPS
    return radar.start_frequency_hz + radar.slope_hz_per_s * (centre / radar.sample_rate_hz - tau)
