"""The cell measurement the estimators share: detection and per-cell measurements of one frame.

The proposed estimator's cell steps 0-4 (docs/method.md sections 4.3-4.11), which the baselines
share (point clouds for ``kellner`` and ``ndt``, the cells of ``modified-doa``): the cube is
checked and conditioned (:func:`_conditioned_samples`), dead channels are left out
(:func:`_drop_dead_channels`); range-Doppler spectra of each chirp group (Eq. 13); CFAR
detection, one synthetic target per cell (Eq. 15); sub-bin range and Doppler of every cell in
every group; angles per cell and group (Eq. 22-24), corrected to each cell's effective carrier
(:func:`_rescale_directions`); cells that fit one plane wave badly are dropped; the geometry of
each cell is referred to the origin. :func:`measure_cells` is the public entry,
:func:`_measure_cells` the same with a stage timer (and linear arrays, for the proposed
estimator).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from radar_odom.array import ArrayGeometry
from radar_odom.dsp.angles import AngleConfig, estimate_angles, steering_vectors
from radar_odom.dsp.cfar import CfarConfig, ca_cfar_2d, os_cfar_2d, suppress_sidelobes
from radar_odom.dsp.range_doppler import (
    cells_at,
    effective_carrier_hz,
    interpolate_peaks,
    range_profiles,
    reference_spectrum,
    values_at_frequency,
    window_response,
)
from radar_odom.egomotion.robust import robust_linear_fit
from radar_odom.egomotion.translation import (
    ambiguity_period_mps,
    aperture_effective_directions,
    locate_scatterers,
    rotation_arms_m,
)
from radar_odom.errors import ConfigError, DataFormatError, EstimationError
from radar_odom.frame import Frame
from radar_odom.radar import SPEED_OF_LIGHT_MPS, RadarConfig

__all__ = [
    "CellConfig",
    "CellExtractionError",
    "DetectedCells",
    "measure_cells",
]


class _Stopwatch:
    """Wall time per named stage, accumulated over the calls."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self._t
        self._t = now


_DEAD_CHANNEL_POWER = 1e-6
"""A channel whose mean power is below this share of the median channel's is dead."""


@dataclass(frozen=True)
class CellConfig:
    """Settings of the detection and per-cell measurements (:func:`measure_cells`).

    The proposed estimator's are :attr:`YuanConfig.cells`; the baselines that share its
    detections (point clouds, modified DOA) take the same defaults.

    Raises
    ------
    ConfigError
        If ``window`` is unknown, a count is out of range, or ``cfar`` / ``angles`` have the
        wrong type.
    """

    window: Literal["none", "hann"] = "hann"
    """Window of the range-Doppler spectra (see :attr:`YuanConfig.window`)."""
    cfar: CfarConfig = field(default_factory=CfarConfig)
    """Detection on the reference channel's range-Doppler power of the first group."""
    detection: Literal["reference", "summed-os"] = "reference"
    """``reference``: CA-CFAR on the reference channel's power (the paper). ``summed-os``:
    OS-CFAR (:func:`~radar_odom.dsp.cfar.os_cfar_2d`) on the power summed over the live
    channels (non-coherent integration), which neither masks cells along dense ridges nor
    misses cells in a null of the reference element."""
    sidelobe_margin_db: float | None = 3.0
    """Sidelobe suppression margin without a window [dB]; None keeps every CFAR detection."""
    max_fit_loss: float | None = 5e-3
    """Largest share of a cell's energy that its best plane wave may leave unexplained (or
    5 / SNR, if larger); None keeps every cell."""
    dynamic_range_db: float = 100.0
    """Detections more than this below the strongest are ignored [dB]."""
    angles: AngleConfig = field(default_factory=lambda: AngleConfig(cost="free-phase"))
    """Angle solver and cost (Eq. 22-24)."""
    max_detections: int = 400
    """At most this many detections, the strongest."""
    min_detections: int = 6
    """Fewer detections, or fewer cells with valid angles, raise :class:`CellExtractionError`
    (0: never)."""
    phase_centre_correction: bool = True
    """Refer directions and ranges to the origin through the real apertures, with the exact
    effective directions and rotation arms (docs/method.md section 4.11)."""
    transmitter_correction: bool = True
    """Use the transmitters' real positions (False: one transmitter at the origin)."""
    carrier_correction: bool = True
    """Scale each cell's angles by its effective carrier (residual video phase)."""
    time_alignment: bool = True
    """Direction of a cell: the mean of its groups' directions (else the first group's)."""
    span_detection: bool = True
    """With several groups: detect the cells, and measure their range, Doppler bin and
    direction, on one long group of every chirp from the first group's start to the last
    group's end; each group's values are taken at the cell's own (long-group) frequency. A
    long group's finer Doppler bins separate scatterers that share a short group's bin, so
    dense scenes give more cells that hold one scatterer (docs/method.md section 4.5)."""
    line_of_sight_compensation: bool = True
    """With ``span_detection``: measure the long group's channel values with each cell's
    quadratic slow-time phase removed, predicted from a first velocity of the Doppler bins
    (a near scatterer crossing the beam changes its radial velocity during the long group,
    which biases its direction; docs/method.md, Eq. (M74)). Planar arrays only; the first
    velocity assumes a static world and a radar at constant velocity."""
    range_migration_compensation: bool = True
    """With ``span_detection``: weight each cell's chirps by the mirror image of the amplitude
    its scatterer's range migration gives it in its range bin, from the cell's sub-bin range and
    its own Doppler value, in every group (docs/method.md, Eq. (M75)). Otherwise the amplitude
    falls or rises across a group as the scatterer leaves its bin's centre, and with the slightly
    different Doppler of each channel that gives the channels different phases: a direction and
    a phase difference that depend on where the scatterer sits in its range bin (up to 3 mm/s
    in ``u . v`` at 3.3 m and 21 m/s). The long group's values are then measured at each
    cell's fractional Doppler bin, as with ``line_of_sight_compensation``; a scatterer whose
    Doppler aliases gets a wrong rate (it is an outlier of the fits anyway)."""
    leakage: bool = False
    """Compute :attr:`DetectedCells.leakage_mps`, the standard deviation of each cell's
    phase-difference ``u . v`` that the other detections' leakage brings (docs/method.md,
    Eq. (M76); a k x k computation over the detections, about 5 ms at 50 and 0.1-0.4 s at 400
    on this project's shared machine; with two or more chirp groups only). Otherwise
    ``leakage_mps`` is None."""

    def __post_init__(self) -> None:
        if self.window not in ("none", "hann"):
            raise ConfigError(f"CellConfig.window must be one of none, hann, got {self.window!r}")
        for name in ("phase_centre_correction", "transmitter_correction", "carrier_correction", "time_alignment",
                     "span_detection", "line_of_sight_compensation", "range_migration_compensation", "leakage"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"CellConfig.{name} must be True or False, got {getattr(self, name)!r}")
        if self.detection not in ("reference", "summed-os"):
            raise ConfigError(f"CellConfig.detection must be one of reference, summed-os, got {self.detection!r}")
        for name, minimum in (("max_detections", 1), ("min_detections", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ConfigError(f"CellConfig.{name} must be an integer >= {minimum}, got {value!r}")
        if not isinstance(self.cfar, CfarConfig) or not isinstance(self.angles, AngleConfig):
            raise ConfigError(
                f"CellConfig.cfar and .angles must be a CfarConfig and an AngleConfig, got "
                f"{type(self.cfar).__name__} and {type(self.angles).__name__}"
            )


class CellExtractionError(EstimationError):
    """A frame gave no usable set of cells; ``n_detections`` says how many there were.

    Parameters
    ----------
    message : str
        What went wrong.
    n_detections : int
        Number of detections (or usable cells) there were; stored as ``n_detections``.
    """

    def __init__(self, message: str, n_detections: int) -> None:
        super().__init__(message)
        self.n_detections = int(n_detections)


@dataclass(frozen=True, eq=False)
class DetectedCells:
    """Detected range-Doppler cells of one frame, measured in each of g chirp groups.

    k cells, g groups of ``length`` chirps starting at ``starts``; arrays are read-only.
    """

    starts: tuple[int, ...]
    """(g,) first chirp of each group."""
    length: int
    """Chirps per group."""
    detection_length: int
    """Chirps of the group the cells were detected on: the long group's
    ``starts[-1] + length - starts[0]`` with ``span_detection``, else ``length``; its Doppler
    bin sets the resolution of ``doppler_bins`` and ``coarse_mps``."""
    array: ArrayGeometry
    """The live channels of the frame's array (dead ones left out), in ``values`` order."""
    range_bins: NDArray[np.int64]
    """(k,) detected range bin."""
    doppler_bins: NDArray[np.int64]
    """(k,) detected (unshifted) Doppler bin of the detection group: the long group of
    ``span_detection`` (of its ``starts[-1] + length - starts[0]`` chirps), else the first."""
    interpolated_range_bins: NDArray[np.float64]
    """(g, k) sub-bin range bin in each group."""
    values: NDArray[np.complex64]
    """(g, k, n_live) the cells' channel values (TDM slot phases removed)."""
    group_directions: NDArray[np.float64]
    """(g, k, 3) unit direction from the origin in each group, corrected to each cell's carrier."""
    coarse_mps: NDArray[np.float64]
    """(k,) u . v from the sub-bin Doppler [m/s] (minus the radial velocity: positive when the
    range shrinks): the long group's with ``span_detection``, else averaged over the groups."""
    ranges_m: NDArray[np.float64]
    """(k,) range at the groups' mean time (the long group's centre with ``span_detection``),
    from the origin [m]."""
    wavelengths_m: NDArray[np.float64]
    """(k,) effective wavelength of each cell's phases [m]."""
    directions: NDArray[np.float64]
    """(k, 3) unit direction from the origin (at the groups' mean time with ``time_alignment``)."""
    effective_directions: NDArray[np.float64]
    """(k, 3) ``a`` with ``u . v`` measured as ``a . v + b . omega`` (see
    :func:`~radar_odom.egomotion.translation.aperture_effective_directions`)."""
    phase_centre_m: NDArray[np.float64]
    """(3,) mean virtual position, the first-order phase centre (zeros without
    ``phase_centre_correction``) [m]."""
    power: NDArray[np.float64]
    """(k,) power of the cell in the detection map (the long group's with ``span_detection``,
    else the first group's)."""
    snr_db: NDArray[np.float64]
    """(k,) CFAR signal-to-noise ratio of the cell in the detection map [dB] (on the long group
    up to ``10 log10(L_s / N_l)`` above a short group's)."""
    fit_loss: NDArray[np.float64]
    """(k,) largest share of the cell's energy its best plane wave leaves unexplained."""
    group_ranges_m: NDArray[np.float64]
    """(g, k) range from the origin in each group [m]."""
    rotation_arms_m: NDArray[np.float64]
    """(k, 3) ``b`` with ``u . v`` measured as ``a . v + b . omega`` [m] (zeros without
    ``phase_centre_correction``; see :func:`~radar_odom.egomotion.translation.rotation_arms_m`)."""
    leakage_mps: NDArray[np.float64] | None = None
    """(k,) standard deviation of the cell's phase-difference ``u . v`` [m/s] that the leakage of
    every other detection (before the gates) brings at the cell's range-Doppler position, from
    the window responses and the detections' amplitudes and Doppler values (Eq. (M76),
    :func:`_leakage_mps`); None unless :attr:`CellConfig.leakage`."""

    def __post_init__(self) -> None:
        for name in (
            "range_bins", "doppler_bins", "interpolated_range_bins", "values", "group_directions",
            "coarse_mps", "ranges_m", "wavelengths_m", "directions", "effective_directions",
            "phase_centre_m", "power", "snr_db", "fit_loss", "group_ranges_m", "rotation_arms_m", "leakage_mps",
        ):
            if getattr(self, name) is not None:
                getattr(self, name).setflags(write=False)

    def __len__(self) -> int:
        return int(self.range_bins.shape[0])


def measure_cells(
    frame: Frame, config: CellConfig | None = None, starts: Sequence[int] = (0,), length: int | None = None
) -> DetectedCells:
    """Detect range-Doppler cells of a frame and measure them in one or more chirp groups.

    The proposed estimator's steps 0-4 (docs/method.md sections 4.3-4.11), which the baselines share:
    dead channels are left out; range-Doppler spectra of each group (Eq. 13); CA-CFAR on the
    reference channel's power of the first group, one synthetic target per cell (Eq. 15);
    sub-bin range and Doppler of every cell in every group; angles per cell and group
    (Eq. 22-24), corrected to each cell's effective carrier; cells that fit one plane wave
    badly are dropped.

    Parameters
    ----------
    frame : Frame
        Raw cube with its radar and array.
    config : CellConfig, optional
        Detection and angle settings; default :class:`CellConfig()` (the proposed estimator's).
    starts : sequence of int
        First chirp of each group, the first one is the detection group (e.g. ``(u0, u1)``).
    length : int, optional
        Chirps per group; default all chirps from the last start.

    Returns
    -------
    DetectedCells

    Raises
    ------
    CellExtractionError
        Non-finite samples anywhere in the cube (not only in the groups used), an all-zero
        cube, fewer than 3 live channels, or fewer than ``min_detections`` detections or cells
        with valid angles.
    ConfigError
        Groups that do not fit in the frame, an empty ``starts``, or a ``config`` that is not
        a :class:`CellConfig`.
    DataFormatError
        ``frame`` is not a :class:`~radar_odom.frame.Frame`.
    """
    if not isinstance(frame, Frame):
        raise DataFormatError(f"measure_cells: expected a Frame, got {type(frame).__name__}")
    config = CellConfig() if config is None else config
    if not isinstance(config, CellConfig):
        raise ConfigError(f"measure_cells: config must be a CellConfig, got {type(config).__name__}")
    starts = tuple(int(s) for s in starts)
    if not starts:
        raise ConfigError("measure_cells: starts must name at least one chirp group, got none")
    length = frame.radar.n_chirps - starts[-1] if length is None else int(length)
    return _measure_cells(frame, config, starts, length, _Stopwatch())


def _fold_sum(items: Sequence[NDArray[Any]]) -> NDArray[Any]:
    """``items[0] + items[1] + ...`` in that order (a new array)."""
    total = items[0] + 0 if len(items) == 1 else items[0] + items[1]
    for item in items[2:]:
        total = total + item
    return total


def _measure_cells(
    frame: Frame, cfg: CellConfig, starts: tuple[int, ...], length: int, clock: _Stopwatch,
    allow_linear: bool = False,
) -> DetectedCells:
    """:func:`measure_cells` with a stage timer; ``allow_linear``: a linear array's cells, their
    directions in the plane of its axis and the boresight (the proposed estimator only)."""
    radar = frame.radar
    need = 1 if allow_linear and frame.array.aperture_rank == 1 else 2
    if frame.array.aperture_rank < need:
        raise ConfigError(
            "3-D directions need a virtual array that spans a plane (two angles); got elements "
            f"spanning {frame.array.aperture_rank} dimension(s): a linear array measures one direction cosine"
        )
    # 0. Every sample must be finite (not only those of the groups in use); a cube far from
    # unit scale is rescaled by a power of two (exact) so that its spectra neither overflow
    # nor underflow in float32. Dead channels are left out.
    cube, array = _drop_dead_channels(_conditioned_samples(frame.cube), frame.array)
    if array is None:
        raise CellExtractionError("fewer than 3 live channels", 0)
    if array.aperture_rank < need:
        reason = "collinear: no 3-D directions" if need == 2 else "at one point: no direction"
        raise CellExtractionError(f"the live channels are {reason}", 0)

    # 1-2. Range-Doppler spectra of the groups (Eq. 13), fast time for every channel. With
    # ``span_detection`` the cells are detected and measured on the one long group of every
    # chirp the groups span (their fast-time transforms are slices of its own).
    span = cfg.span_detection and len(starts) > 1
    if span:
        span_length = starts[-1] + length - starts[0]
        long_profiles = range_profiles(cube, radar, starts[0], span_length, cfg.window)
        profiles = [long_profiles[:, s - starts[0] : s - starts[0] + length, :] for s in starts]
        detect_profiles, detect_length = long_profiles, span_length
    else:
        profiles = [range_profiles(cube, radar, start, length, cfg.window) for start in starts]
        detect_profiles, detect_length = profiles[0], length
    # A non-finite sample spreads over every range bin of its chirp: bin 0 shows it.
    if not all(np.all(np.isfinite(prof[:, :, 0])) for prof in profiles):
        raise CellExtractionError("non-finite samples in the chirp groups", 0)
    clock.lap("fft")

    # 3. CFAR on the first group's power, one synthetic target per cell: CA-CFAR on the
    # reference channel (the paper), or OS-CFAR on the power summed over the live channels.
    if cfg.detection == "summed-os":
        power = _fold_sum(
            [np.abs(reference_spectrum(detect_profiles, c, cfg.window)) ** 2 for c in range(cube.shape[0])]
        )
    else:
        power = np.abs(reference_spectrum(detect_profiles, 0, cfg.window)) ** 2
    power[: 1 if cfg.window == "none" else 2, :] = 0.0  # DC leakage, not a scatterer
    if cfg.detection == "summed-os":
        det = os_cfar_2d(power, cfg.cfar, n_integrated=int(cube.shape[0]))
    else:
        det = ca_cfar_2d(power, cfg.cfar)
    if len(det):  # cells far below the strongest are leakage of the spectra, not scatterers
        det = det.subset(det.power >= det.power[0] * 10 ** (-cfg.dynamic_range_db / 10))
    if cfg.sidelobe_margin_db is not None and cfg.window == "none":  # drop copies of strong cells
        det = suppress_sidelobes(det, detect_length, cfg.sidelobe_margin_db, n_range=power.shape[0])
    m, n = det.range_bins[: cfg.max_detections], det.doppler_bins[: cfg.max_detections]
    clock.lap("cfar")
    if m.size < cfg.min_detections:
        raise CellExtractionError(f"{m.size} detections, fewer than {cfg.min_detections}", int(m.size))

    # Sub-bin range and Doppler of each cell in every group, and the cells' channel values.
    long_migration = None
    if span:
        # Each group's values at the cell's own frequency, measured on the long group (finer
        # Doppler bins separate scatterers that share a short group's bin).
        long_rb, long_db, long_z = interpolate_peaks(detect_profiles, m, n, cfg.window)
        signed_db = np.where(long_db >= span_length / 2, long_db - span_length, long_db)
        coarse = -signed_db * radar.velocity_resolution_mps(span_length)  # u . v = -dR/dt
        # Eq. (M75): each scatterer's offset from its range bin at a group's centre and its
        # range rate in bins per chirp, from its sub-bin range and its own Doppler value. The
        # offset moves by the chirps between the long group's centre and group g's (the same
        # count whichever sample a window is centred on: both centres shift alike).
        group_migration: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = [None] * len(starts)
        if cfg.range_migration_compensation:
            rate = -coarse * radar.pri_s / radar.range_resolution_m
            long_migration = (long_rb - m, rate)
            group_migration = [
                (long_rb - m + rate * (s - starts[0] + (length - 1) / 2 - (span_length - 1) / 2), rate) for s in starts
            ]
        at = [
            values_at_frequency(prof, m, long_db * (length / span_length), cfg.window, mig)
            for prof, mig in zip(profiles, group_migration)
        ]
        rbs, zs = [a[0] for a in at], [a[1] for a in at]
    else:
        peaks = [interpolate_peaks(prof, m, n, cfg.window) for prof in profiles]
        rbs = [p[0] for p in peaks]
        zs = [p[2] for p in peaks]
        signed_db = _fold_sum([p[1] for p in peaks]) / len(peaks)
        signed_db = np.where(signed_db >= length / 2, signed_db - length, signed_db)
        coarse = -signed_db * radar.velocity_resolution_mps(length)  # u . v = -dR/dt
    # Eq. (M76): what every detection leaks into every other's values, as a standard deviation
    # of the phase-difference u . v (the detection group's sub-bin range and Doppler).
    leakage = _leakage_mps(
        m, long_rb if span else rbs[0], n, (long_db if span else peaks[0][1]), coarse,
        np.asarray(det.power[: m.size], dtype=np.float64), radar, detect_length, length,
        starts[-1] - starts[0], cfg.window,
    ) if cfg.leakage and len(starts) > 1 else None
    clock.lap("cells")
    # Each TDM channel's slot adds the Doppler phase of its time offset.
    tdm_phase = (
        np.exp(-4j * np.pi / radar.wavelength_m * np.outer(coarse, array.channel_time_offsets_s))
        if array.is_tdm else None
    )
    zs = [_calibrated(z, array, tdm_phase) for z in zs]
    if span:
        long_z = _calibrated(long_z, array, tdm_phase)

    # 4. Angles per cell in every group (Eq. 22-24), and on the long group.
    dirs = [estimate_angles(z, array, radar.wavelength_m, cfg.angles).directions for z in zs]
    long_dir = estimate_angles(long_z, array, radar.wavelength_m, cfg.angles).directions if span else None
    curvature = None
    if span and cfg.line_of_sight_compensation and array.aperture_rank >= 2:
        # A near scatterer's radial velocity changes during the long group: its values, and
        # so its direction, are measured again with that change's quadratic phase removed.
        curvature = _slow_time_curvature(long_dir, coarse, long_rb * radar.range_resolution_m, radar, span_length)
    if span and (curvature is not None or long_migration is not None):
        # ... and with its range migration's amplitude made even about the group's centre (M75).
        long_z = _calibrated(
            cells_at(detect_profiles, m, long_db, cfg.window, curvature, long_migration), array, tdm_phase
        )
        long_dir = estimate_angles(long_z, array, radar.wavelength_m, cfg.angles).directions
    clock.lap("angles")
    ok = np.all(np.isfinite(dirs[0]), axis=1)
    for d in dirs[1:] + ([long_dir] if span else []):
        ok = ok & np.all(np.isfinite(d), axis=1)
    ok = ok & (rbs[0] > 0.5)
    # A cell holding several scatterers fits one plane wave badly: its beam-fit loss
    # 1 - |Y^H Z|^2 / (n |Z|^2) is large (noise alone gives about 1 / SNR). With the long
    # group, its values decide (a short group's values at the cell's frequency still carry
    # the leakage of neighbours the long group resolves).
    snr = 10 ** (det.snr_db[: m.size] / 10)
    if span:
        loss = 1 - _beam_fit(long_z, long_dir, array, radar)
    else:
        loss = 1 - np.minimum.reduce([_beam_fit(z, d, array, radar) for z, d in zip(zs, dirs)])
    if cfg.max_fit_loss is not None:
        ok &= loss <= np.maximum(cfg.max_fit_loss, 5.0 / np.maximum(snr, 1e-12))
    if np.count_nonzero(ok) < cfg.min_detections:
        raise CellExtractionError("too few cells with valid angles", int(np.count_nonzero(ok)))
    m, n, coarse = m[ok], n[ok], coarse[ok]
    rbs, zs, dirs = [rb[ok] for rb in rbs], [z[ok] for z in zs], [d[ok] for d in dirs]
    if span:
        long_rb, long_dir = long_rb[ok], long_dir[ok]
        ranges = long_rb * radar.range_resolution_m
    else:
        ranges = _fold_sum(rbs) / len(rbs) * radar.range_resolution_m
    # Each cell's phases scale with its effective carrier (residual video phase included).
    # (the carrier at the sampled window's centre, :attr:`RadarConfig.sampled_carrier_hz`,
    # when the residual video phase is not corrected).
    carrier = effective_carrier_hz(radar, ranges, cfg.window) if cfg.carrier_correction else np.full(
        ranges.shape, radar.sampled_carrier_hz
    )
    wavelengths = SPEED_OF_LIGHT_MPS / carrier
    dirs = [_rescale_directions(d, radar.sampled_carrier_hz / carrier, array) for d in dirs]
    if span:
        long_dir = _rescale_directions(long_dir, radar.sampled_carrier_hz / carrier, array)

    # Geometry of each cell, referred to the origin: the scatterer that reproduces each
    # group's fitted direction and range through the real apertures, and at the groups' mean
    # time the exact a and b of u . v = a . v + b . omega (translation module, Eq. (*)).
    group_ranges = [rb * radar.range_resolution_m for rb in rbs]
    if cfg.phase_centre_correction:
        tx, rx = _channel_apertures(array, cfg.transmitter_correction)
        points = [locate_scatterers(d, r, tx, rx) for d, r in zip(dirs, group_ranges)]
        centre = (tx + rx).mean(axis=0)
    else:
        points = [d * r[:, None] for d, r in zip(dirs, group_ranges)]
        centre = np.zeros(3)
    group_ranges = [np.linalg.norm(p, axis=1) for p in points]
    dirs = [p / r[:, None] for p, r in zip(points, group_ranges)]
    if span:  # the long group is centred on the groups' mean time
        mid = locate_scatterers(long_dir, ranges, tx, rx) if cfg.phase_centre_correction else long_dir * ranges[:, None]
    else:
        mid = _fold_sum(points) / len(points)
    u = mid if cfg.time_alignment else dirs[0].copy()
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    ranges = np.linalg.norm(mid, axis=1)
    if cfg.phase_centre_correction:
        u_eff = aperture_effective_directions(ranges[:, None] * u, tx, rx)
        arms = rotation_arms_m(ranges[:, None] * u, tx, rx)
    else:
        u_eff, arms = u, np.zeros_like(u)
    return DetectedCells(
        starts=starts,
        length=int(length),
        detection_length=int(detect_length),
        array=array,
        range_bins=m,
        doppler_bins=n,
        interpolated_range_bins=np.stack(rbs),
        values=np.stack(zs),
        group_directions=np.stack(dirs),
        coarse_mps=coarse,
        ranges_m=ranges,
        wavelengths_m=wavelengths,
        directions=u,
        effective_directions=u_eff,
        phase_centre_m=np.array(centre, dtype=np.float64),
        power=np.array(det.power[: ok.size][ok], dtype=np.float64),
        snr_db=np.array(det.snr_db[: ok.size][ok], dtype=np.float64),
        fit_loss=loss[ok],
        group_ranges_m=np.stack(group_ranges),
        rotation_arms_m=arms,
        leakage_mps=None if leakage is None else leakage[ok],
    )


def _leakage_mps(
    m: NDArray[np.int64], rb: NDArray[np.float64], n: NDArray[np.int64], db: NDArray[np.float64],
    coarse: NDArray[np.float64], power: NDArray[np.float64], radar: RadarConfig, detect_length: int,
    length: int, separation: int, window: Literal["none", "hann"],
) -> NDArray[np.float64]:
    """(k,) standard deviation [m/s] of each detection's phase-difference ``u . v`` from the
    leakage of all the others, Eq. (M76) of docs/method.md.

    Detection j (true amplitude ``A_j = sqrt(power_j) / (W_r(rb_j - m_j) W_L(db_j - n_j))``, the
    peak's power undone by the window's response at its sub-bin offsets) adds to the values of
    cell k, at k's own sub-bin range and frequency, a tone of relative amplitude
    ``e_jk = (A_j / A_k) W_r(rb_j - rb_k) W(db_j - db_k)`` (W_r the fast-time window's response,
    W the slow-time one's on the group's own bins) and of a phase that is random for the
    purpose. (The response at k's integer bin instead, ``W_r(rb_j - m_k) / W_r(rb_k - m_k)``,
    larger for neighbours across a bin edge, was measured worse: docs/method.md section 4.14.)
    Between the two phase-difference groups, ``s`` chirps apart, its phase moves relative to
    k's by ``alpha = 2 pi dv / P`` (dv its u . v less k's, P the ambiguity period): the phase
    difference errs by ``e (sin(theta + alpha) - sin theta)``, variance ``e^2 (1 - cos alpha)``
    rad^2, times ``(P / 2 pi)^2``. On the detection group (the directions' values) the same tone
    turns k's fitted direction towards j's by at most about ``e`` of their difference, an error
    ``e dv`` in ``u . v``, half of it in variance over the random phase. Leakage of different
    detections adds in variance. Without a separate detection group, both use the group.
    The relative amplitude is capped at 1 (a weak cell beside a strong one, common without a
    window, is then as uncertain as a cell holding two equal tones: the first-order model
    says nothing beyond that). The detections are those the cells come from: the first
    ``max_detections`` after the dynamic-range cut (and, without a window, the sidelobe
    suppression), before the angle and beam-fit gates.
    """
    k = m.size
    if k < 2:
        return np.zeros(k)
    period = float(ambiguity_period_mps(radar, int(separation)))
    # Each detection's own response at its readout, and its true amplitude.
    own_r = window_response(window, radar.n_samples, rb - m)
    own_d = window_response(window, detect_length, _wrapped(db - n, detect_length))
    amp = np.sqrt(np.maximum(power, 0.0)) / np.maximum(own_r * own_d, 1e-12)
    # (k, j): j's range response at k's sub-bin range, and the Doppler offset in the detection
    # group's bins.
    across_r = window_response(window, radar.n_samples, rb[None, :] - rb[:, None])
    offset = _wrapped(db[None, :] - db[:, None], detect_length)
    ratio = amp[None, :] * across_r / np.maximum(amp, 1e-30)[:, None]
    np.fill_diagonal(ratio, 0.0)
    dv = coarse[None, :] - coarse[:, None]
    detection = np.minimum(ratio * window_response(window, detect_length, offset), 1.0)
    group = np.minimum(ratio * window_response(window, length, offset * (length / detect_length)), 1.0)
    phase = (period / (2 * np.pi)) ** 2 * np.sum(group**2 * (1 - np.cos(2 * np.pi * dv / period)), axis=1)
    direction = 0.5 * np.sum((detection * dv) ** 2, axis=1)
    return np.sqrt(phase + direction)


def _wrapped(bins: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Bin offsets wrapped into [-n / 2, n / 2)."""
    return (np.asarray(bins, dtype=np.float64) + n / 2) % n - n / 2


def _calibrated(
    z: NDArray[np.complexfloating], array: ArrayGeometry, tdm_phase: NDArray[np.complexfloating] | None
) -> NDArray[np.complexfloating]:
    """(k, n) channel values with the calibration gains divided out (recorded = ideal x gain) and
    the TDM slots' Doppler phases ``tdm_phase`` (k, n) removed (docs/method.md section 4.7)."""
    if array.channel_calibration is not None:
        z = z / array.channel_calibration.astype(np.complex64)
    if tdm_phase is not None:
        z = z * tdm_phase
    return z


def _slow_time_curvature(
    directions: NDArray[np.float64], coarse: NDArray[np.float64], ranges: NDArray[np.float64],
    radar: RadarConfig, length: int,
) -> NDArray[np.float64] | None:
    """Quadratic slow-time phase of each cell over a group of ``length`` chirps [rad per chirp^2]
    (docs/method.md, Eq. (M74)), or None when no first velocity can be fitted.

    A static scatterer seen from a radar moving at v has ``d^2R/dt^2 = (|v|^2 - (u . v)^2) / R``;
    its slow-time phase ``-(4 pi / lambda) R(t)`` then has the quadratic coefficient
    ``(2 pi / lambda) T^2 d^2R/dt^2`` per chirp^2. v is a robust fit of the cells' Doppler values
    on their directions (RANSAC, threshold 0.2 of the group's Doppler bin, fixed seed); each
    cell's own Doppler value gives its u . v. Moving scatterers get a wrong curvature; they are
    the velocity fits' outliers in any case.
    """
    good = np.all(np.isfinite(directions), axis=1) & np.isfinite(coarse) & (ranges > 0)
    if np.count_nonzero(good) < 6:
        return None
    threshold = 0.2 * radar.velocity_resolution_mps(length)
    try:
        fit = robust_linear_fit(
            directions[good][:, None, :], coarse[good][:, None], np.random.default_rng(0),
            min_cells=3, dof_per_cell=1.0, threshold=threshold,
        )
    except EstimationError:
        return None
    if not np.all(np.isfinite(fit.x)):
        return None
    speed2 = float(fit.x @ fit.x)
    accel = np.maximum(speed2 - coarse**2, 0.0) / np.maximum(ranges, radar.range_resolution_m)
    return np.where(good, 2 * np.pi / radar.wavelength_m * accel * radar.pri_s**2, 0.0)


def _channel_apertures(
    array: ArrayGeometry, transmitter_correction: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(n_virtual, 3) transmitter and receiver position of each channel [m]; without
    ``transmitter_correction``, every transmitter at the origin and the receivers at the
    virtual positions (the model of :meth:`~radar_odom.array.ArrayGeometry.from_virtual`)."""
    if transmitter_correction:
        return array.channel_tx_positions_m, array.channel_rx_positions_m
    return np.zeros((array.n_virtual, 3)), array.element_positions_m


def _beam_fit(
    z: NDArray[np.complexfloating], directions: NDArray[np.float64], array: ArrayGeometry, radar: RadarConfig
) -> NDArray[np.float64]:
    """Share of each cell's energy that one plane wave from its direction explains, (k,)."""
    y = steering_vectors(np.nan_to_num(directions), array, radar.wavelength_m)
    num = np.abs(np.sum(z * np.conj(y), axis=1)) ** 2
    den = np.sum(np.abs(z) ** 2, axis=1) * z.shape[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, 0.0)


def _drop_dead_channels(
    cube: NDArray[np.complexfloating], array: ArrayGeometry
) -> tuple[NDArray[np.complexfloating], ArrayGeometry | None]:
    """Remove channels with (almost) no power; None when fewer than 3 remain."""
    sample = cube[:, :: max(1, cube.shape[1] // 4), ::4]
    power = np.mean(sample.real**2 + sample.imag**2, axis=(1, 2))
    power = np.where(np.isfinite(power), power, np.inf)  # non-finite channels are caught later
    live = power > _DEAD_CHANNEL_POWER * np.median(power)
    if np.all(live):
        return cube, array
    if np.count_nonzero(live) < 3:
        return cube, None
    return cube[live], array.subset(live)


_SAFE_PEAK_RANGE = (2.0**-30, 2.0**30)
"""A cube whose largest |Re|, |Im| lies in this range is used as it is; outside, it is scaled
by a power of two to a peak in [0.5, 1). Range-Doppler gains (up to n_samples * n_chirps) and
powers then stay far inside float32 (1e-38 to 3e38)."""


def _conditioned_samples(cube: NDArray[np.complexfloating]) -> NDArray[np.complexfloating]:
    """The cube, checked finite and, when far from unit scale, scaled by a power of two.

    Every estimator is invariant to the cube's scale; a power-of-two factor changes no
    mantissa, so the estimate is that of the unscaled cube.

    Raises
    ------
    CellExtractionError
        If any sample is NaN or infinite (the frame is invalid), or all samples are zero.
    """
    data = np.asarray(cube)
    peak = max(float(np.max(np.abs(data.real))), float(np.max(np.abs(data.imag)))) if data.size else 0.0
    if not np.isfinite(peak):
        bad = int(np.count_nonzero(~np.isfinite(data)))
        raise CellExtractionError(
            f"non-finite samples: {bad} of {data.size} samples are NaN or infinite (all samples must be finite)", 0
        )
    if peak == 0.0:
        raise CellExtractionError("all samples are zero: no signal", 0)
    if _SAFE_PEAK_RANGE[0] <= peak <= _SAFE_PEAK_RANGE[1]:
        return data
    _, exponent = np.frexp(peak)
    return data * data.real.dtype.type(np.ldexp(1.0, -int(exponent)))


def _rescale_directions(
    directions: NDArray[np.float64], factor: NDArray[np.float64], array: ArrayGeometry
) -> NDArray[np.float64]:
    """Directions fitted with the centre wavelength, corrected to each cell's own.

    The phases constrain the components of u along the array's extent, and they scale with
    the carrier: those components are multiplied by ``factor`` (f_centre / f_cell); the
    component normal to a planar array follows from |u| = 1, keeping its sign.
    """
    pos = array.element_positions_m - array.element_positions_m.mean(axis=0)
    _, sv, vt = np.linalg.svd(pos, full_matrices=False) if pos.shape[0] >= 3 else (None, np.zeros(3), np.eye(3))
    span = vt[sv > 1e-6 * max(sv.max(), 1e-12)] if sv.size else np.zeros((0, 3))
    inplane = (directions @ span.T) @ span
    normal = directions - inplane
    inplane = inplane * factor[:, None]
    norm_normal = np.linalg.norm(normal, axis=1, keepdims=True)
    want = np.sqrt(np.clip(1 - np.sum(inplane**2, axis=1, keepdims=True), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = np.where(norm_normal > 0, normal * want / norm_normal, normal)
    out = inplane + normal
    return out / np.linalg.norm(out, axis=1, keepdims=True)
