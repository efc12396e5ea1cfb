"""Ego-motion results, the estimator interface and the registry of estimators by name."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.registry import registrar
from radar_odom.frame import Frame

__all__ = [
    "AXES",
    "UNOBSERVED_VARIANCE",
    "EgoMotion",
    "ego_motion_from_json",
    "partial_ego_motion",
    "Estimator",
    "ESTIMATORS",
    "register_estimator",
    "make_estimator",
    "estimate",
    "build_config",
]

UNOBSERVED_VARIANCE = 1e6
"""Variance given to a component an estimator does not observe [(m/s)^2 or (rad/s)^2]: its
value is 0, and 1e6 (a standard deviation of 1000 m/s or rad/s) says it claims nothing."""

AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
"""Names of the six components, in the order of :attr:`EgoMotion.twist` and the covariance."""


@dataclass(frozen=True, eq=False)
class EgoMotion:
    """The radar's motion over one update, in its own frame, with its uncertainty.

    An estimate that could not be made (too few detections, bad samples) has
    ``valid = False``, NaN velocities and an infinite covariance diagonal: it claims nothing.
    The velocities are those of the paper's output (Algorithm 2; docs/method.md
    section 4.20): (vx, vy, vz) from Eq. 27 and the angular rates from Eq. 30 (or a robust
    replacement), in the radar frame. The arrays are stored read-only.

    Raises
    ------
    ConfigError
        If the vectors are not (3,), the covariance is not (6, 6), or ``valid`` is not a bool.
    """

    time_s: float
    """Time the estimate refers to [s] (the midpoint between the two chirp groups' centres)."""
    velocity_mps: NDArray[np.float64]
    """(3,) velocity (vx, vy, vz) [m/s]."""
    angular_velocity_radps: NDArray[np.float64]
    """(3,) angular velocity about x, y, z (pitch, roll, yaw rate in the paper's naming) [rad/s]."""
    covariance: NDArray[np.float64]
    """(6, 6) covariance of (vx, vy, vz, wx, wy, wz) [SI units squared]."""
    n_detections: int
    """Number of range-Doppler cells used."""
    valid: bool
    """False when the frame could not be estimated."""
    method: str = ""
    """Registered name of the estimator that made it."""
    diagnostics: Mapping[str, Any] = field(default_factory=dict)
    """Free-form details (inlier counts, residual scales, reason of invalidity)."""

    def __post_init__(self) -> None:
        v = np.array(self.velocity_mps, dtype=np.float64)
        w = np.array(self.angular_velocity_radps, dtype=np.float64)
        cov = np.array(self.covariance, dtype=np.float64)
        if v.shape != (3,) or w.shape != (3,) or cov.shape != (6, 6):
            raise ConfigError(
                f"EgoMotion needs velocity (3,), angular velocity (3,), covariance (6, 6); got {v.shape}, {w.shape}, {cov.shape}"
            )
        for arr in (v, w, cov):
            arr.setflags(write=False)
        object.__setattr__(self, "velocity_mps", v)
        object.__setattr__(self, "angular_velocity_radps", w)
        object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "time_s", float(self.time_s))
        object.__setattr__(self, "n_detections", int(self.n_detections))
        if not isinstance(self.valid, (bool, np.bool_)):
            raise ConfigError(f"EgoMotion.valid must be a bool (True or False), got {self.valid!r}")
        object.__setattr__(self, "valid", bool(self.valid))

    @property
    def twist(self) -> NDArray[np.float64]:
        """(6,) (vx, vy, vz [m/s], wx, wy, wz [rad/s])."""
        return np.concatenate([self.velocity_mps, self.angular_velocity_radps])

    @property
    def std(self) -> NDArray[np.float64]:
        """(6,) standard deviations from the covariance diagonal ([m/s] x 3, [rad/s] x 3)."""
        return np.sqrt(np.diag(self.covariance))

    @classmethod
    def invalid(cls, time_s: float, n_detections: int, reason: str, method: str = "") -> "EgoMotion":
        """A result that claims nothing: NaN estimates, infinite variances.

        Parameters
        ----------
        time_s : float
            Time the estimate would refer to [s].
        n_detections : int
            Number of cells that were available.
        reason : str
            Why no estimate was made; stored as ``diagnostics["reason"]``.
        method : str
            Registered name of the estimator.

        Returns
        -------
        EgoMotion
            With ``valid = False``, NaN velocities and covariance ``diag(inf)``.
        """
        return cls(
            time_s,
            np.full(3, np.nan),
            np.full(3, np.nan),
            np.diag(np.full(6, np.inf)),
            n_detections,
            False,
            method,
            {"reason": reason},
        )

    def to_json(self, truth_velocity: ArrayLike | None = None, truth_angular: ArrayLike | None = None) -> dict[str, Any]:
        """JSON-ready dict; non-finite numbers become None. An invalid result adds ``reason``;
        with truth, ``error`` (estimate - truth) is added.

        Parameters
        ----------
        truth_velocity : (3,) array, optional
            True velocity [m/s].
        truth_angular : (3,) array, optional
            True angular velocity [rad/s]; ``error`` is added only when both are given.

        Returns
        -------
        dict
            Keys ``time_s``, ``method``, ``velocity_mps`` (3 floats), ``angular_velocity_radps``
            (3 floats), ``covariance`` (6 x 6 nested lists), ``valid``, ``n_detections``, and
            optionally ``reason`` and ``error`` (``velocity_mps``, ``angular_velocity_radps``).
            Diagnostics are not included.
        """

        def clean(a: NDArray[np.float64]) -> Any:
            return [clean(x) for x in a] if np.ndim(a) else (float(a) if np.isfinite(a) else None)

        out: dict[str, Any] = {
            "time_s": clean(np.float64(self.time_s)),
            "method": self.method,
            "velocity_mps": clean(self.velocity_mps),
            "angular_velocity_radps": clean(self.angular_velocity_radps),
            "covariance": clean(self.covariance),
            "valid": self.valid,
            "n_detections": self.n_detections,
        }
        if not self.valid:
            out["reason"] = str(self.diagnostics.get("reason", "invalid"))
        if truth_velocity is not None and truth_angular is not None:
            out["error"] = {
                "velocity_mps": clean(self.velocity_mps - np.asarray(truth_velocity, dtype=float)),
                "angular_velocity_radps": clean(self.angular_velocity_radps - np.asarray(truth_angular, dtype=float)),
            }
        return out


def ego_motion_from_json(data: Mapping[str, Any]) -> EgoMotion:
    """The :class:`EgoMotion` of one :meth:`EgoMotion.to_json` dict (diagnostics other than the reason are lost).

    Parameters
    ----------
    data : mapping
        As written by :meth:`EgoMotion.to_json` (None stands for a non-finite number: NaN in
        the vectors, inf in the covariance of an invalid estimate).

    Returns
    -------
    EgoMotion

    Raises
    ------
    DataFormatError
        If a key is missing or a value has the wrong shape or type.
    """
    try:
        def arr(key: str, fill: float) -> NDArray[np.float64]:
            return np.array(
                [[fill if x is None else x for x in row] for row in data[key]]
                if key == "covariance"
                else [fill if x is None else x for x in data[key]],
                dtype=np.float64,
            )

        valid = data["valid"]
        if not isinstance(valid, bool):
            raise TypeError(f"valid must be true or false, got {valid!r}")
        return EgoMotion(
            float(data["time_s"]),
            arr("velocity_mps", np.nan),
            arr("angular_velocity_radps", np.nan),
            arr("covariance", np.inf),
            int(data["n_detections"]),
            valid,
            str(data.get("method", "")),
            {"reason": data["reason"]} if "reason" in data else {},
        )
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise DataFormatError(f"ego-motion JSON: expected the keys of EgoMotion.to_json, got an error: {exc}") from None


def partial_ego_motion(
    time_s: float,
    values: Mapping[int, float] | Sequence[float],
    covariance: ArrayLike,
    observed: Sequence[int],
    n_detections: int,
    method: str,
    diagnostics: Mapping[str, Any],
) -> EgoMotion:
    """An :class:`EgoMotion` of which only some of the six components are estimated.

    Parameters
    ----------
    time_s : float
        Time of the estimate [s].
    values : (m,) sequence
        Estimates of the observed components, in the order of ``observed``.
    covariance : (m, m) array
        Their covariance, in the squared units of the components ([m/s]^2, [rad/s]^2).
    observed : sequence of int
        Indices into (vx, vy, vz, wx, wy, wz) of the estimated components.
    n_detections, method, diagnostics : int, str, mapping
        As :class:`EgoMotion`.

    Returns
    -------
    EgoMotion
        Unobserved components are 0 with variance :data:`UNOBSERVED_VARIANCE` and no
        correlation; ``valid`` is True.
    """
    idx = np.asarray(observed, dtype=np.intp)
    twist = np.zeros(6)
    twist[idx] = np.asarray(values, dtype=np.float64)
    cov = np.diag(np.full(6, UNOBSERVED_VARIANCE))
    cov[np.ix_(idx, idx)] = np.asarray(covariance, dtype=np.float64)
    return EgoMotion(time_s, twist[:3], twist[3:], cov, n_detections, True, method, dict(diagnostics))


@runtime_checkable
class Estimator(Protocol):
    """A per-frame ego-motion estimator.

    Implementations register under :attr:`name` with :data:`register_estimator`, take their
    configuration as a config object or keyword options, and never modify the frame.
    """

    name: ClassVar[str]
    """Registered name (set by :data:`register_estimator`)."""

    def process_frame(self, frame: Frame) -> EgoMotion:
        """Estimate the radar's motion over one frame.

        Parameters
        ----------
        frame : Frame
            Raw cube (n_virtual, n_chirps, n_samples) with its radar and array.

        Returns
        -------
        EgoMotion
            Velocity [m/s] and angular velocity [rad/s] in the radar frame, or an invalid
            result when the frame cannot be estimated.
        """
        ...


ESTIMATORS: dict[str, type] = {}
"""Registered estimators by name. The built-in ones register when their modules are imported,
which importing the package :mod:`radar_odom.egomotion` does (this module imports no estimator)."""

register_estimator = registrar(ESTIMATORS, "estimator")
"""Class decorator factory: ``@register_estimator("name")`` registers an estimator class."""


C = TypeVar("C")


def build_config(owner: str, config_type: Callable[..., C], config: C | None, options: Mapping[str, Any]) -> C:
    """An estimator's config from either a config object or keyword options (not both).

    Raises :class:`ConfigError` naming ``owner`` for both at once or for unknown options.

    Parameters
    ----------
    owner : str
        Name used in error messages (e.g. the estimator's class name).
    config_type : callable
        The config class, called as ``config_type(**options)``.
    config : config_type instance or None
        A ready config; returned unchanged when given.
    options : mapping of str to any
        Keyword options for ``config_type``.

    Returns
    -------
    config_type instance
        ``config`` if given, else ``config_type(**options)`` (the defaults when empty).

    Raises
    ------
    ConfigError
        If both ``config`` and ``options`` are given, an option is unknown (a ``TypeError``
        from ``config_type``), or the config's own validation fails.
    """
    if config is not None and options:
        raise ConfigError(f"{owner}: give either config or keyword options, not both")
    if config is not None:
        return config
    try:
        return config_type(**options)
    except TypeError as exc:
        raise ConfigError(f"{owner}: {exc}") from None


def make_estimator(name: str, **options: Any) -> Estimator:
    """An estimator instance by registered name, with its config options as keywords.

    Parameters
    ----------
    name : str
        Registered name: ``"yuan"``, ``"yuan-pattern-search"``, ``"yuan-paper"``,
        ``"modified-doa"``, ``"kellner"``, ``"kellner-2d"``, ``"ndt"`` or one registered by
        the user.
    **options
        Passed to the estimator's constructor (its config fields, or ``config=``).

    Returns
    -------
    Estimator

    Raises
    ------
    ConfigError
        If ``name`` is not registered or an option is invalid.
    """
    if name not in ESTIMATORS:
        raise ConfigError(f"unknown estimator {name!r}; registered: {', '.join(sorted(ESTIMATORS))}")
    return ESTIMATORS[name](**options)


def estimate(frame: Frame, method: str = "yuan", **options: Any) -> EgoMotion:
    """One call from a frame to an ego-motion estimate.

    Parameters
    ----------
    frame : Frame
        Raw cube with its radar and array (e.g. from :func:`radar_odom.io.load_frame`).
    method : str
        Registered estimator name (``yuan`` by default).
    **options
        The estimator's configuration fields.

    Returns
    -------
    EgoMotion
        Velocity [m/s] and angular velocity [rad/s] of the radar in its own frame.

    Raises
    ------
    DataFormatError
        If ``frame`` is not a :class:`~radar_odom.frame.Frame`.
    ConfigError
        If ``method`` is not registered or an option is invalid.
    """
    if not isinstance(frame, Frame):
        raise DataFormatError(f"estimate: expected a Frame, got {type(frame).__name__}")
    return make_estimator(method, **options).process_frame(frame)
