"""Yaw rate from registering each radar's static detections against its previous scan.

The Doppler profile measures each radar's velocity, and the yaw rate only through differences
between radars: the lateral speed at radars ahead of the rear axle, which a yaw error common to
their mountings biases (``delta v_x / x``), and the left-right difference of forward speeds over
a short lever, which azimuth errors that vary across the field of view bias. Neither bias averages
out along a drive (docs/real_recordings.md). The rotation between two scans of one radar does not
depend on either: a mounting error turns both scans alike, and an azimuth error that depends on the
azimuth moves a scatterer seen at nearly the same azimuth alike in both. So the rotation between
consecutive scans of the same radar, found by registering their static points, is an independent
measurement of the yaw rate, and the one that holds the heading over long stretches.

The registration is a two-dimensional point-to-point ICP: nearest neighbours from
:class:`scipy.spatial.cKDTree`, the matching radius shrinking each iteration, and the rotation
of the matched pairs in closed form (the planar case of the Kabsch solution). By default the
translation is not solved but held at the Doppler's (the scan's velocity times the interval,
known to millimetres), and the rotation is solved about the sensor: the points' distance from the
sensor is then the lever, and a translation across the view cannot pass for a rotation. It is
written here rather than taken from a point-cloud library (Open3D, KISS-ICP) because the scans
are planar and small (tens of points) and those libraries' registrations are three-dimensional
and bring large binary dependencies for a few lines of arithmetic.

Causal: :class:`ScanRegistration` keeps each radar's last scan only, and a measurement uses the
current scan and that one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from radar_odom.datasets.base import Scan
from radar_odom.errors import ConfigError, DataFormatError

__all__ = ["RegistrationConfig", "ScanRegistration", "YawRateMeasurement", "register_planar"]


@dataclass(frozen=True)
class RegistrationConfig:
    """How consecutive scans of a radar are registered (:class:`ScanRegistration`).

    Raises
    ------
    ConfigError
        If a distance, time or count is not positive, or the gates are not ordered.
    """

    max_iterations: int = 20
    """ICP iterations at most."""
    initial_gate_m: float = 1.0
    """Largest distance of a matched pair in the first iteration [m]: the prediction from the
    Doppler twist is good to a few centimetres over one scan interval, the scatterers' own
    non-repeatability (a different part of a car, a post) is tens of centimetres."""
    final_gate_m: float = 0.3
    """The gate shrinks by 20 % per iteration down to this [m]."""
    min_pairs: int = 8
    """A registration with fewer matched pairs gives no measurement."""
    max_interval_s: float = 0.2
    """The previous scan of the radar must be at most this much older [s] (about 2.5 cycles of a
    13-Hz radar); otherwise the scan only becomes the next one's reference."""
    point_error_floor_m: float = 0.05
    """Lower bound of the matched pairs' per-axis spread used for the rotation's uncertainty
    [m], so that a registration of a few almost identical points does not claim a perfect
    rotation."""
    yaw_model_error_rad: float = 0.002
    """Rotation error per registration beyond the pairs' residuals [rad]: the static scatterers
    are not the same physical points from scan to scan (a pair's errors are correlated along a
    facade), which the residuals do not show. Chosen on the first half of RadarScenes sequence
    105 (the normalised errors' RMS within the filter's gate 1.07 and 1.06 for the front radars,
    1.23 and 1.38 for the side radars) and checked on the second (0.94, 0.84; 1.37, 1.16):
    ``evaluation/registration_errors.py``, docs/real_recordings.md."""
    max_azimuth_sweep_rad: float = 0.05
    """A registration whose points moved in azimuth (apart from the rotation: the parallax of the
    translation) by more than this on average gives no measurement [rad]. Its premise, that an
    azimuth error depending on the azimuth moves a scatterer alike in both scans, fails when
    the scatterer is seen at another azimuth: on RadarScenes sequence 105 the side radars'
    registrations with a parallax of 0.06-0.1 rad have median yaw-rate errors of -0.012 and
    +0.019 rad/s, those below 0.06 rad within +-0.004, and the front radars' (mostly below
    0.02 rad) within +-0.003 (``evaluation/registration_errors.py``)."""
    translation_from_doppler: bool = True
    """Hold the translation between the scans at the Doppler's (the scan's own velocity times the
    interval, known to millimetres) and solve the rotation alone, about the sensor. False: the
    rigid motion is solved whole, and the rotation is confounded with a translation across the
    points' view, which drags a side-looking radar's registrations (its world passes across)."""

    def __post_init__(self) -> None:
        for name in ("initial_gate_m", "final_gate_m", "max_interval_s", "point_error_floor_m", "max_azimuth_sweep_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"RegistrationConfig.{name} must be a positive finite number, got {value!r}")
        value = self.yaw_model_error_rad
        if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ConfigError(f"RegistrationConfig.yaw_model_error_rad must be a finite number >= 0, got {value!r}")
        for name in ("max_iterations", "min_pairs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"RegistrationConfig.{name} must be a positive integer, got {value!r}")
        if not isinstance(self.translation_from_doppler, bool):
            raise ConfigError(
                f"RegistrationConfig.translation_from_doppler must be True or False, got {self.translation_from_doppler!r}"
            )
        if self.min_pairs < 3:
            raise ConfigError(f"RegistrationConfig.min_pairs must be at least 3, got {self.min_pairs!r}")
        if self.final_gate_m > self.initial_gate_m:
            raise ConfigError(
                f"RegistrationConfig.final_gate_m ({self.final_gate_m}) must not exceed initial_gate_m ({self.initial_gate_m})"
            )


@dataclass(frozen=True)
class PlanarRegistration:
    """The rigid motion that maps a previous scan's points onto the current scan's."""

    rotation_rad: float
    """``q = R(rotation) p + translation`` for a point p of the previous scan [rad]."""
    translation_m: NDArray[np.float64]
    """(2,) [m]."""
    rotation_std_rad: float
    """The rotation's standard deviation from the matched pairs' residuals alone [rad]."""
    n_pairs: int
    azimuth_sweep_rad: float
    """How far the matched points moved in azimuth between the scans apart from the rotation
    (the parallax of the sensor's translation), averaged with the weights the rotation gives
    them (their squared lever: the distance from the sensor with the translation held, from
    the centroid otherwise) [rad]: 0 for a world seen at the same azimuths in both scans, about
    ``v dt / r`` for a radar looking across its motion."""
    scale_sensitivity_rad: float
    """The registration's response to an error of both scans' azimuth scale [rad per unit
    scale]: an error ``s`` turns it by ``s`` times this (of the order of the sweep)."""


def _rot(angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def register_planar(
    previous: NDArray[np.float64],
    current: NDArray[np.float64],
    initial_rotation_rad: float,
    initial_translation_m: NDArray[np.float64],
    config: RegistrationConfig | None = None,
    translation_covariance: NDArray[np.float64] | None = None,
) -> PlanarRegistration | None:
    """Point-to-point ICP of two planar point sets, from an initial guess.

    Parameters
    ----------
    previous, current : (n, 2), (m, 2) arrays
        Points [m]; ``current ~ R previous + t``.
    initial_rotation_rad, initial_translation_m
        The guess (from the Doppler twist).
    config : RegistrationConfig, optional
    translation_covariance : (2, 2) array, optional
        Given: the translation is known (``initial_translation_m``, with this covariance [m^2])
        and only the rotation is solved, about the points' origin (the sensor); its
        uncertainty carries the translation's. None: the rigid motion is solved whole.

    Returns
    -------
    PlanarRegistration or None
        None when fewer than ``min_pairs`` pairs match within the gate at some iteration.
    """
    from scipy.spatial import cKDTree

    cfg = config or RegistrationConfig()
    p = np.asarray(previous, dtype=np.float64)
    q = np.asarray(current, dtype=np.float64)
    for name, arr in (("previous", p), ("current", q)):
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise DataFormatError(f"register_planar: {name} must be an (n, 2) array of points, got shape {arr.shape}")
    if len(p) < cfg.min_pairs or len(q) < cfg.min_pairs:
        return None
    tree = cKDTree(q)
    angle = float(initial_rotation_rad)
    t = np.asarray(initial_translation_m, dtype=np.float64).reshape(2)
    known = translation_covariance is not None
    if known:
        t_cov = np.asarray(translation_covariance, dtype=np.float64)
        if t_cov.shape != (2, 2) or not np.all(np.isfinite(t_cov)):
            raise DataFormatError(f"register_planar: translation_covariance must be a finite (2, 2) array, got {t_cov!r}")
    gate = cfg.initial_gate_m
    a = b = None
    for _ in range(cfg.max_iterations):
        moved = p @ _rot(angle).T + t
        dist, idx = tree.query(moved, distance_upper_bound=gate)
        hit = np.isfinite(dist)
        if np.count_nonzero(hit) < cfg.min_pairs:
            return None
        a, b = p[hit], q[idx[hit]]
        if known:
            new_angle, new_t = _rotation_about_origin(a, b - t), t
        else:
            new_angle = _closed_form(a, b)
            new_t = b.mean(axis=0) - _rot(new_angle) @ a.mean(axis=0)
        converged = abs(new_angle - angle) < 1e-7 and float(np.max(np.abs(new_t - t))) < 1e-6
        angle, t = new_angle, new_t
        if converged and gate <= cfg.final_gate_m:
            break
        gate = max(cfg.final_gate_m, 0.8 * gate)
    assert a is not None and b is not None
    # The rotation's uncertainty from the pairs' residuals, each pair with its own (a sandwich
    # estimate: the closed form's rotation moves by sum(c_i x r_i) / sum |c_i|^2 for residuals
    # r_i at levers c_i from the sensor (translation held) or the centroid (solved), so radar
    # points whose cross-range error grows with the range count as they are), at least the
    # floor's isotropic spread.
    resid = b - (a @ _rot(angle).T + t)
    c = a if known else a - a.mean(axis=0)  # the levers: about the sensor, or the centroid
    lever = np.sum(c**2, axis=1)
    spread = float(np.sum(lever))
    n = len(a)
    cross = c[:, 0] * resid[:, 1] - c[:, 1] * resid[:, 0]
    sandwich = float(np.sum(cross**2)) * n / max(n - (1 if known else 3), 1) / max(spread, 1e-12) ** 2
    floor = cfg.point_error_floor_m**2 / max(spread, 1e-12)
    if known:
        # A translation error dt turns the rotation about the origin by -n (mean(a) x dt) / spread.
        mean_a = a.mean(axis=0)
        g = -n / max(spread, 1e-12) * np.array([-mean_a[1], mean_a[0]])
        sandwich += float(g @ t_cov @ g)
    # How far the matched points moved in azimuth apart from the rotation itself (parallax).
    moved = np.angle(np.exp(1j * (np.arctan2(b[:, 1], b[:, 0]) - np.arctan2(a[:, 1], a[:, 0]) - angle)))
    sweep = float(np.sum(lever * moved) / spread) if spread > 0 else 0.0
    # The closed form's response to an error of both scans' azimuth scale: the pairs' azimuths
    # scaled by 1 + eps, the rotation solved again.
    eps = 1e-3
    if known:
        sensitivity = (_rotation_about_origin(_scaled(a, eps), _scaled(b, eps) - t) - _rotation_about_origin(a, b - t)) / eps
    else:
        sensitivity = (_closed_form(_scaled(a, eps), _scaled(b, eps)) - _closed_form(a, b)) / eps
    return PlanarRegistration(angle, t, math.sqrt(max(sandwich, floor)), n, sweep, sensitivity)


def _closed_form(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """The rotation of the least-squares rigid motion ``b ~ R a + t`` [rad]."""
    h = (a - a.mean(axis=0)).T @ (b - b.mean(axis=0))
    return math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])


def _rotation_about_origin(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """The rotation of the least-squares ``b ~ R a`` (no translation) [rad]."""
    h = a.T @ b
    return math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])


def _scaled(points: NDArray[np.float64], eps: float) -> NDArray[np.float64]:
    """Points with their azimuths scaled by ``1 + eps``."""
    r = np.hypot(points[:, 0], points[:, 1])
    az = np.arctan2(points[:, 1], points[:, 0]) * (1 + eps)
    return np.column_stack([r * np.cos(az), r * np.sin(az)])


@dataclass(frozen=True)
class YawRateMeasurement:
    """A radar's yaw rate over the interval since its previous scan, from registration."""

    time_s: float
    """The current scan's time [s]."""
    sensor_id: int
    yaw_rate_radps: float
    """The mean yaw rate over the interval ending at the scan's time [rad/s]."""
    std_radps: float
    """Its standard deviation [rad/s]: (R3) of docs/real_recordings.md, the pairs' residuals, the
    translation's uncertainty, the azimuth-scale term and the model error, over the interval."""
    interval_s: float
    n_pairs: int
    azimuth_sweep_rad: float
    """The pairs' weighted azimuth change (:attr:`PlanarRegistration.azimuth_sweep_rad`) [rad]."""


def sensor_points(scan: Scan, mask: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
    """(n, 2) points of a scan in its sensor's plane [m] (ground projection when it has elevation)."""
    r, az = scan.range_m, scan.azimuth_rad
    if scan.elevation_rad is not None:
        r = r * np.cos(scan.elevation_rad)
    pts = np.column_stack([r * np.cos(az), r * np.sin(az)])
    ok = np.all(np.isfinite(pts), axis=1)
    if mask is not None:
        ok &= mask
    return pts[ok]


class ScanRegistration:
    """Yaw-rate measurements from each radar's consecutive scans (causal: it keeps one scan per radar).

    Parameters
    ----------
    config : RegistrationConfig, optional
    azimuth_scale_std : float
        Relative error of the radars' azimuth scale [1], the statement of
        :attr:`radar_odom.planar_odometry.ScanVelocityConfig.azimuth_scale_std`: it turns a
        registration by its :attr:`PlanarRegistration.scale_sensitivity_rad` times ``s``, an
        error shared by all its pairs, added to its uncertainty. It matters for a radar looking
        across the motion (a side radar's points sweep by ``v dt / r``), hardly for one looking
        ahead.
    """

    def __init__(self, config: RegistrationConfig | None = None, azimuth_scale_std: float = 0.02) -> None:
        if isinstance(azimuth_scale_std, bool) or not (
            isinstance(azimuth_scale_std, (int, float)) and math.isfinite(azimuth_scale_std) and azimuth_scale_std >= 0
        ):
            raise ConfigError(f"ScanRegistration: azimuth_scale_std must be a finite number >= 0, got {azimuth_scale_std!r}")
        self.config = config or RegistrationConfig()
        self.azimuth_scale_std = float(azimuth_scale_std)
        self._last: dict[int, tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]] = {}

    def measure(
        self,
        scan: Scan,
        static: NDArray[np.bool_] | None,
        sensor_velocity_mps: NDArray[np.float64],
        yaw_rate_radps: float,
        velocity_covariance: NDArray[np.float64] | None = None,
    ) -> YawRateMeasurement | None:
        """Register the scan's static points against the radar's previous scan.

        Parameters
        ----------
        scan : Scan
        static : (n,) bool array or None
            Which detections are static (the Doppler fit's inliers); None: the scan is skipped
            (its Doppler fit failed or the filter rejected it) and the radar's previous scan stays
            the next one's reference, while it is recent enough (``max_interval_s``).
        sensor_velocity_mps : (2,) array
            The sensor's velocity in its own frame (the scan's Doppler fit); its mean with the
            previous scan's gives the initial guess and, with ``translation_from_doppler``, the
            translation between the scans [m/s].
        yaw_rate_radps : float
            The vehicle's yaw rate, for the initial guess [rad/s].
        velocity_covariance : (2, 2) array, optional
            The velocity's covariance [(m/s)^2], carried into the rotation's uncertainty when the
            translation is held at the Doppler's; None: taken as exact.

        Returns
        -------
        YawRateMeasurement or None
            None for a radar's first scan, after a gap, or when the registration fails.
        """
        cfg = self.config
        if static is None:
            return None
        static = np.asarray(static)
        if static.dtype != np.bool_ or static.shape != scan.range_m.shape:
            raise DataFormatError(
                f"ScanRegistration.measure: static must be a boolean mask of the scan's {scan.range_m.size} "
                f"detections, got {static.dtype} of shape {static.shape}"
            )
        velocity = np.asarray(sensor_velocity_mps, dtype=np.float64).reshape(-1)
        if velocity.shape != (2,) or not np.all(np.isfinite(velocity)) or not math.isfinite(yaw_rate_radps):
            raise DataFormatError(
                "ScanRegistration.measure: expected a finite (2,) sensor velocity and a finite yaw rate, got "
                f"{sensor_velocity_mps!r} and {yaw_rate_radps!r}"
            )
        v_cov = np.zeros((2, 2)) if velocity_covariance is None else np.asarray(velocity_covariance, dtype=np.float64)
        if v_cov.shape != (2, 2) or not np.all(np.isfinite(v_cov)):
            raise DataFormatError(f"ScanRegistration.measure: velocity_covariance must be a finite (2, 2) array, got {v_cov!r}")
        pts = sensor_points(scan, static)
        previous = self._last.get(scan.sensor_id)
        self._last[scan.sensor_id] = (scan.time_s, pts, velocity, v_cov)
        if previous is None:
            return None
        dt = scan.time_s - previous[0]
        if not (0 < dt <= cfg.max_interval_s):
            return None
        # Points fixed in the world seen from the sensor after it moved along an arc, turning by
        # theta = omega dt at the interval's mean velocity v: the chord is R(theta / 2) v dt in
        # the previous frame, so q = R(-theta) p - R(-theta / 2) v dt in the current one.
        rot0 = -float(yaw_rate_radps) * dt
        mean_velocity = 0.5 * (previous[2] + velocity)
        t0 = -_rot(rot0 / 2) @ (mean_velocity * dt)
        t_cov = None
        if cfg.translation_from_doppler:
            # The two scans' velocity errors persist from scan to scan: their mean's covariance
            # is taken as theirs (fully correlated).
            half = _rot(rot0 / 2)
            t_cov = dt**2 * half @ (0.5 * (previous[3] + v_cov)) @ half.T
        reg = register_planar(previous[1], pts, rot0, t0, cfg, translation_covariance=t_cov)
        if reg is None or abs(reg.azimuth_sweep_rad) > cfg.max_azimuth_sweep_rad:
            return None
        scale = self.azimuth_scale_std * reg.scale_sensitivity_rad
        std = math.sqrt(reg.rotation_std_rad**2 + scale**2 + cfg.yaw_model_error_rad**2) / dt
        return YawRateMeasurement(
            scan.time_s, scan.sensor_id, -reg.rotation_rad / dt, std, dt, reg.n_pairs, reg.azimuth_sweep_rad
        )
