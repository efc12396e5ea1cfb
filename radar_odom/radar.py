"""The FMCW radar model: chirp, sampling and frame parameters (paper Table I).

All quantities are SI. The 77 GHz carrier is the centre of the ramp: a chirp sweeps
``carrier_hz - bandwidth_hz / 2`` to ``carrier_hz + bandwidth_hz / 2``; the slow-time and
across-element phases scale with the centre frequency, so :attr:`RadarConfig.wavelength_m`
is ``c / carrier_hz`` (METHOD.md section 2).

References
----------
.. [1] S. Yuan, S. Zhu, F. Fioranelli, A. G. Yarovoy, "3-D Ego-Motion Estimation Using
   Multi-Channel FMCW Radar", IEEE Trans. Radar Systems, vol. 1, 2023, Table I.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

from radar_odom.errors import ConfigError

__all__ = ["SPEED_OF_LIGHT_MPS", "MIN_CARRIER_HZ", "MAX_CARRIER_HZ", "RadarConfig"]

SPEED_OF_LIGHT_MPS = 299_792_458.0
"""Speed of light in vacuum [m/s]."""


MIN_CARRIER_HZ = 1e9
"""Lowest plausible carrier [Hz]: FMCW radars operate from L band (1-2 GHz) upwards."""
MAX_CARRIER_HZ = 300e9
"""Highest plausible carrier [Hz]: the top of the millimetre-wave band (automotive radars use
24, 60-64 and 76-81 GHz; imaging radars reach 120-300 GHz). A carrier outside
[MIN_CARRIER_HZ, MAX_CARRIER_HZ] is taken for a unit mistake (GHz for Hz, THz for GHz)."""


def _require_positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not (
        isinstance(value, numbers.Real) and math.isfinite(value) and value > 0
    ):
        raise ConfigError(f"RadarConfig.{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class RadarConfig:
    """Chirp, sampling and frame parameters of an FMCW radar.

    The default is the radar of the paper's Table I. Instances are immutable and
    validated on creation: impossible or implausible settings raise
    :class:`~radar_odom.errors.ConfigError` naming the field. The checks: every rate, time and
    frequency positive and finite; ``carrier_hz`` within [:data:`MIN_CARRIER_HZ`,
    :data:`MAX_CARRIER_HZ`] (1-300 GHz); the swept bandwidth below the carrier; a chirp no
    longer than ``pri_s``; a frame period no shorter than its chirps; ``n_samples`` and
    ``n_chirps`` positive integers; ``beat_sign`` the integer -1 or +1.
    """

    carrier_hz: float = 77e9
    """Centre frequency of the chirp ramp [Hz]."""
    slope_hz_per_s: float = 62.5e12
    """Chirp slope mu [Hz/s] (62.5 MHz/us)."""
    sample_rate_hz: float = 32e6
    """Complex (I/Q) ADC sampling rate fs [Hz]."""
    n_samples: int = 512
    """ADC samples per chirp."""
    pri_s: float = 20e-6
    """Pulse repetition interval T [s]: the slow-time sampling period of every virtual channel."""
    n_chirps: int = 256
    """Chirps per frame L_d."""
    frame_period_s: float = 18.5e-3
    """Time from the start of one frame to the start of the next [s]."""
    beat_sign: Literal[-1, 1] = -1
    """Sign of the beat frequency: -1 as the paper's Eq. 11 (tone exp(-j 2 pi mu gamma t),
    slow-time phase exp(-j 2 pi f_d T l)), +1 for radars that deliver the complex conjugate."""

    def __post_init__(self) -> None:
        for name in ("carrier_hz", "slope_hz_per_s", "sample_rate_hz", "pri_s", "frame_period_s"):
            _require_positive(name, getattr(self, name))
        for name in ("n_samples", "n_chirps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"RadarConfig.{name} must be a positive integer, got {value!r}")
        if (
            isinstance(self.beat_sign, bool)
            or not isinstance(self.beat_sign, numbers.Integral)
            or self.beat_sign not in (-1, 1)
        ):
            raise ConfigError(f"RadarConfig.beat_sign must be the integer -1 or +1, got {self.beat_sign!r}")
        if not MIN_CARRIER_HZ <= self.carrier_hz <= MAX_CARRIER_HZ:
            raise ConfigError(
                f"RadarConfig.carrier_hz must be between {MIN_CARRIER_HZ / 1e9:g} and {MAX_CARRIER_HZ / 1e9:g} GHz "
                f"(FMCW radar carriers), got {self.carrier_hz:.6g} Hz"
            )
        if self.chirp_duration_s > self.pri_s * (1 + 1e-12):
            raise ConfigError(
                "RadarConfig.n_samples / sample_rate_hz: the chirp lasts "
                f"{self.chirp_duration_s * 1e6:.3f} us, longer than pri_s = {self.pri_s * 1e6:.3f} us"
            )
        if self.bandwidth_hz >= self.carrier_hz:
            raise ConfigError(
                f"RadarConfig.slope_hz_per_s: the sweep of {self.bandwidth_hz:.4g} Hz (slope x n_samples / "
                f"sample_rate_hz) must be below carrier_hz = {self.carrier_hz:.4g} Hz"
            )
        if self.frame_period_s < self.chirps_duration_s * (1 - 1e-12):
            raise ConfigError(
                f"RadarConfig.frame_period_s = {self.frame_period_s * 1e3:.4g} ms is shorter than the "
                f"{self.n_chirps} chirps of a frame ({self.chirps_duration_s * 1e3:.4g} ms)"
            )

    @property
    def wavelength_m(self) -> float:
        """Wavelength at the centre frequency, c / f0 [m]."""
        return SPEED_OF_LIGHT_MPS / self.carrier_hz

    @property
    def chirp_duration_s(self) -> float:
        """Sampled chirp duration Tc = n_samples / fs [s]."""
        return self.n_samples / self.sample_rate_hz

    @property
    def bandwidth_hz(self) -> float:
        """Swept bandwidth B = mu Tc [Hz]."""
        return self.slope_hz_per_s * self.chirp_duration_s

    @property
    def start_frequency_hz(self) -> float:
        """Frequency at the first ADC sample of a chirp [Hz]."""
        return self.carrier_hz - self.bandwidth_hz / 2

    @property
    def range_resolution_m(self) -> float:
        """Range bin size c / (2 B) [m]."""
        return SPEED_OF_LIGHT_MPS / (2 * self.bandwidth_hz)

    @property
    def max_range_m(self) -> float:
        """Largest unambiguous range with complex sampling, fs c / (2 mu) [m]."""
        return self.sample_rate_hz * SPEED_OF_LIGHT_MPS / (2 * self.slope_hz_per_s)

    @property
    def chirps_duration_s(self) -> float:
        """Time taken by the chirps of one frame, n_chirps * pri_s [s]."""
        return self.n_chirps * self.pri_s

    @property
    def max_radial_velocity_mps(self) -> float:
        """Unambiguous radial velocity, +- lambda / (4 T) [m/s]."""
        return self.wavelength_m / (4 * self.pri_s)

    def doppler_resolution_hz(self, n_chirps: int | None = None) -> float:
        """Doppler bin size 1 / (N T) [Hz] for a DFT over ``n_chirps`` chirps (default: the frame).

        Parameters
        ----------
        n_chirps : int, optional
            DFT length N in chirps; default :attr:`n_chirps`.

        Returns
        -------
        float
            Doppler frequency resolution [Hz].

        Raises
        ------
        ConfigError
            If ``n_chirps`` is not a positive integer.
        """
        return 1.0 / (self._chirp_count(n_chirps) * self.pri_s)

    def velocity_resolution_mps(self, n_chirps: int | None = None) -> float:
        """Radial velocity bin size lambda / (2 N T) [m/s] for a DFT over ``n_chirps`` chirps.

        Parameters
        ----------
        n_chirps : int, optional
            DFT length N in chirps; default :attr:`n_chirps`.

        Returns
        -------
        float
            Radial velocity resolution [m/s] (with ``f_d = 2 v_r / lambda``).

        Raises
        ------
        ConfigError
            If ``n_chirps`` is not a positive integer.
        """
        return self.wavelength_m / (2 * self._chirp_count(n_chirps) * self.pri_s)

    def _chirp_count(self, n_chirps: int | None) -> int:
        n = self.n_chirps if n_chirps is None else n_chirps
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"n_chirps must be a positive integer, got {n!r}")
        return n
