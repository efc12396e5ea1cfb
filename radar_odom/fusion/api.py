"""One call from a sequence of ego-motion estimates to a body trajectory."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from radar_odom.egomotion.base import EgoMotion
from radar_odom.errors import ConfigError
from radar_odom.fusion.base import BACKENDS, FusionBackend, FusionConfig, PoseEstimate, RadarStep, as_pose, make_steps
from radar_odom.fusion.trajectory import Trajectory

__all__ = ["fuse", "fuse_modes", "make_backend", "online_trajectory", "run_backend"]

MODES = ("online", "smoothed")
"""What a back end can give: the newest pose after each step (causal), or every pose from all steps."""


def _load_builtin() -> None:
    """Import the modules that register the built-in back ends."""
    import radar_odom.fusion.dead_reckoning  # noqa: F401
    import radar_odom.fusion.ekf  # noqa: F401
    import radar_odom.fusion.graph  # noqa: F401
    import radar_odom.fusion.imu  # noqa: F401

    try:  # the radar-inertial filter, where present
        import radar_odom.fusion.ekf_imu  # noqa: F401
    except ImportError:
        pass


def backend_class(name: str) -> type:
    """The registered back-end class of ``name`` (its ``modes`` and ``needs_imu`` answer what it can do).

    Parameters
    ----------
    name : str
        Registered back-end name.

    Returns
    -------
    type
        The class.

    Raises
    ------
    ConfigError
        If ``name`` is not registered.
    """
    _load_builtin()
    if name not in BACKENDS:
        raise ConfigError(f"unknown fusion back end {name!r}; registered: {', '.join(sorted(BACKENDS))}")
    return BACKENDS[name]


def make_backend(
    name: str, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None, **options: Any
) -> FusionBackend:
    """A fusion back end by registered name (``dead-reckoning``, ``ekf``, ``gtsam-batch``,
    ``gtsam-isam2``, ``gtsam-imu``, ...), ready to be fed :class:`RadarStep` objects.

    Parameters
    ----------
    name : str
        Registered back-end name.
    initial_pose : (4, 4) array, optional
        Body-to-world pose at the first boundary (translation [m]); identity when None.
    config : FusionConfig, optional
        Priors and noise densities; defaults when None.
    **options
        Back-end specific keywords (``imu=`` for the back ends that need an IMU).

    Returns
    -------
    FusionBackend

    Raises
    ------
    ConfigError
        If ``name`` is not registered, ``initial_pose`` is not a rigid transform, or an
        option is missing or invalid.
    """
    return backend_class(name)(initial_pose, config, **options)


def run_backend(
    steps: Sequence[RadarStep],
    backend: str,
    modes: Sequence[str] | None = None,
    *,
    initial_pose: ArrayLike | None = None,
    imu: Any | None = None,
    config: FusionConfig | None = None,
) -> dict[str, Trajectory]:
    """Feed body steps to one back end and collect its online and/or smoothed trajectory.

    Parameters
    ----------
    steps : sequence of RadarStep
        From :func:`~radar_odom.fusion.base.make_steps` or a :class:`~radar_odom.fusion.base.StepBuilder`.
    backend : str
        Registered back-end name.
    modes : sequence of {"online", "smoothed"}, optional
        What to return; every mode the back end has when None.
    initial_pose : (4, 4) array, optional
        Body-to-world pose at the first boundary; identity when None.
    imu : ImuMeasurements, optional
        Required by (and only given to) back ends with ``needs_imu``.
    config : FusionConfig, optional
        Priors and noise densities; defaults when None.

    Returns
    -------
    dict
        Mode -> Trajectory. The online trajectory holds, for each boundary, the pose the back
        end returned right after that step (it never saw a later step).

    Raises
    ------
    ConfigError
        If the back end is unknown, lacks a mode asked for, or the IMU is missing or not used.
    """
    cls = backend_class(backend)
    wanted = tuple(cls.modes if modes is None else modes)
    for mode in wanted:
        if mode not in cls.modes:
            raise ConfigError(f"fusion back end {backend!r} gives {', '.join(cls.modes)}; expected one of them, got {mode!r}")
    options: dict[str, Any] = {}
    if cls.needs_imu:
        if imu is None:
            raise ConfigError(f"fusion: back end {backend!r} expected imu=ImuMeasurements, got None")
        options["imu"] = imu
    elif imu is not None:
        raise ConfigError(f"fusion: imu measurements are only used by the back ends that need one ({', '.join(n for n, c in sorted(BACKENDS.items()) if c.needs_imu)}), got {backend!r}")
    fusion = make_backend(backend, initial_pose, config, **options)
    online = [fusion.add(step) for step in steps]
    out: dict[str, Trajectory] = {}
    if "smoothed" in wanted or ("online" in wanted and cls.modes == ("online",)):
        full = fusion.trajectory()
        if "smoothed" in wanted:
            out["smoothed"] = full
        if "online" in wanted and cls.modes == ("online",):
            out["online"] = full  # an online-only back end's trajectory is its online poses
    if "online" in wanted and "online" not in out:
        cfg = config or FusionConfig()
        out["online"] = online_trajectory(
            as_pose("initial_pose", initial_pose), steps[0].t_start_s, online, cfg.initial_pose_std, backend
        )
    return {m: out[m] for m in wanted}


def online_trajectory(
    initial_pose: np.ndarray, t_start_s: float, poses: Sequence[PoseEstimate], initial_pose_std: float, name: str
) -> Trajectory:
    """The online trajectory: the initial pose, then each pose as a back end returned it.

    Parameters
    ----------
    initial_pose : (4, 4) array
        Body-to-world pose at ``t_start_s``.
    t_start_s : float
        Start of the first step [s].
    poses : sequence of PoseEstimate
        What ``add`` returned, step by step.
    initial_pose_std : float
        Standard deviation of the initial pose [m, rad] (its covariance).
    name : str
        Name stored in the trajectory.

    Returns
    -------
    Trajectory
        ``len(poses) + 1`` poses; covariances when every pose has one.
    """
    times = np.array([t_start_s] + [p.time_s for p in poses])
    matrices = np.array([initial_pose] + [p.pose for p in poses])
    covs = None
    if all(p.covariance is not None for p in poses):
        covs = np.array([initial_pose_std**2 * np.eye(6)] + [p.covariance for p in poses])
    bridged = np.array([False] + [p.bridged for p in poses])
    return Trajectory(times, matrices, covs, name, bridged)


def fuse_modes(
    estimates: Sequence[EgoMotion],
    backend: str = "gtsam-batch",
    modes: Sequence[str] | None = None,
    *,
    extrinsics: ArrayLike | None = None,
    initial_pose: ArrayLike | None = None,
    imu: Any | None = None,
    config: FusionConfig | None = None,
) -> dict[str, Trajectory]:
    """:func:`fuse` for several modes from one run of the back end (mode -> Trajectory).

    Parameters
    ----------
    estimates, backend, extrinsics, initial_pose, imu, config
        As :func:`fuse`.
    modes : sequence of {"online", "smoothed"}, optional
        Every mode the back end has when None.

    Returns
    -------
    dict
        Mode -> Trajectory.

    Raises
    ------
    ConfigError, DataFormatError, EstimationError
        As :func:`fuse`.
    """
    cfg = config or FusionConfig()
    steps = make_steps(estimates, extrinsics, cfg)
    return run_backend(steps, backend, modes, initial_pose=initial_pose, imu=imu, config=cfg)


def fuse(
    estimates: Sequence[EgoMotion],
    backend: str = "gtsam-batch",
    *,
    mode: Literal["online", "smoothed"] | None = None,
    extrinsics: ArrayLike | None = None,
    initial_pose: ArrayLike | None = None,
    imu: Any | None = None,
    robust: Literal["none", "huber", "cauchy"] | None = None,
    config: FusionConfig | None = None,
) -> Trajectory:
    """Fuse per-update radar ego-motion estimates into the vehicle body's trajectory.

    Parameters
    ----------
    estimates : sequence of EgoMotion
        Radar-frame estimates at strictly increasing times (at least two, one valid).
        Invalid ones are bridged from the past only (see
        :class:`~radar_odom.fusion.base.StepBuilder`); the poses after them have ``bridged = True``.
    backend : str
        ``dead-reckoning``, ``ekf``, ``ekf-imu``, ``gtsam-batch``, ``gtsam-isam2`` or ``gtsam-imu``.
    mode : {"online", "smoothed"}, optional
        ``online``: each pose as the back end knew it right after its step (causal);
        ``smoothed``: every pose from all the steps. None: smoothed where the back end smooths,
        else online.
    extrinsics : (4, 4) array, optional
        Radar pose in the body frame ``T_br`` (radar to body); identity when None.
    initial_pose : (4, 4) array, optional
        Body-to-world pose at the first boundary ``tau_0``; identity when None.
    imu : ImuMeasurements, optional
        Body-frame IMU samples covering the boundaries; required by (and only used by) the
        back ends with an IMU.
    robust : {"none", "huber", "cauchy"}, optional
        Robust loss on the radar factors of the graph back ends; None keeps ``config.robust``.
    config : FusionConfig, optional
        Priors, vehicle model and noise densities; defaults when None.

    Returns
    -------
    Trajectory
        ``N + 1`` body poses at the update boundaries (see :mod:`radar_odom.fusion.base`),
        with per-pose covariances where the back end has them. The inputs are not modified.

    Raises
    ------
    ConfigError
        If ``backend`` is unknown or lacks ``mode``, ``imu`` is missing for a back end that
        needs it or given to another, or a pose or option is invalid.
    DataFormatError
        If the estimates are not EgoMotion with at least two strictly increasing finite times,
        or a valid estimate's covariance is not a covariance.
    EstimationError
        If no estimate is valid.
    """
    from dataclasses import replace

    cfg = config or FusionConfig()
    if robust is not None and robust != cfg.robust:
        cfg = replace(cfg, robust=robust)
    if mode is None:
        mode = "smoothed" if "smoothed" in backend_class(backend).modes else "online"
    return fuse_modes(
        estimates, backend, (mode,), extrinsics=extrinsics, initial_pose=initial_pose, imu=imu, config=cfg
    )[mode]
