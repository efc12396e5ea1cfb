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
    "signed_doppler_bins",
    "doppler_bin_to_velocity",
    "range_bin_to_range",
]

WindowName = Literal["none", "hann", "hamming", "blackman"]


def _window(name: WindowName, n: int) -> NDArray[np.float64] | None:
    if name == "none":
        return None
    funcs = {"hann": np.hanning, "hamming": np.hamming, "blackman": np.blackman}
    if name not in funcs:
        raise ConfigError(f"window must be one of none, hann, hamming, blackman, got {name!r}")
    return funcs[name](n)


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
    """Signed Doppler bin of each unshifted index: 0..N/2-1, then -N/2..-1."""
    idx = np.arange(length)
    return np.where(idx < (length + 1) // 2, idx, idx - length)


def doppler_bin_to_velocity(bins: ArrayLike, radar: RadarConfig, length: int) -> NDArray[np.float64]:
    """Radial velocity [m/s] of (fractional, signed) Doppler bins of a ``length``-chirp group."""
    return np.asarray(bins, dtype=np.float64) * radar.velocity_resolution_mps(int(length))


def range_bin_to_range(bins: ArrayLike, radar: RadarConfig) -> NDArray[np.float64]:
    """Range [m] of (fractional) range bins."""
    return np.asarray(bins, dtype=np.float64) * radar.range_resolution_m
