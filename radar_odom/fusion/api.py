"""One call from a sequence of ego-motion estimates to a body trajectory."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

from numpy.typing import ArrayLike

from radar_odom.egomotion.base import EgoMotion
from radar_odom.errors import ConfigError
from radar_odom.fusion.base import BACKENDS, FusionBackend, FusionConfig, make_steps
from radar_odom.fusion.trajectory import Trajectory

__all__ = ["fuse", "make_backend"]


def _load_builtin() -> None:
    """Import the modules that register the built-in back ends."""
    import radar_odom.fusion.dead_reckoning  # noqa: F401
    import radar_odom.fusion.ekf  # noqa: F401
    import radar_odom.fusion.graph  # noqa: F401
    import radar_odom.fusion.imu  # noqa: F401


def make_backend(
    name: str, initial_pose: ArrayLike | None = None, config: FusionConfig | None = None, **options: Any
) -> FusionBackend:
    """A fusion back end by registered name (``dead-reckoning``, ``ekf``, ``gtsam-batch``,
    ``gtsam-isam2``, ``gtsam-imu``), ready to be fed :class:`RadarStep` objects.

    Parameters
    ----------
    name : str
        Registered back-end name.
    initial_pose : (4, 4) array, optional
        Body-to-world pose at the first boundary (translation [m]); identity when None.
    config : FusionConfig, optional
        Priors and noise densities; defaults when None.
    **options
        Back-end specific keywords (``imu=`` for ``gtsam-imu``).

    Returns
    -------
    FusionBackend

    Raises
    ------
    ConfigError
        If ``name`` is not registered, ``initial_pose`` is not a rigid transform, or an
        option is missing or invalid.
    """
    _load_builtin()
    if name not in BACKENDS:
        raise ConfigError(f"unknown fusion back end {name!r}; registered: {', '.join(sorted(BACKENDS))}")
    return BACKENDS[name](initial_pose, config, **options)


def fuse(
    estimates: Sequence[EgoMotion],
    backend: str = "gtsam-batch",
    *,
    extrinsics: ArrayLike | None = None,
    initial_pose: ArrayLike | None = None,
    imu: Any | None = None,
    robust: Literal["none", "huber", "cauchy"] = "none",
    config: FusionConfig | None = None,
) -> Trajectory:
    """Fuse per-update radar ego-motion estimates into the vehicle body's trajectory.

    Parameters
    ----------
    estimates : sequence of EgoMotion
        Radar-frame estimates at strictly increasing times (at least two, one valid).
        Invalid ones are bridged from their valid neighbours with inflated covariance
        (``gtsam-imu``: by the IMU alone); the poses after them have ``bridged = True``.
    backend : str
        ``dead-reckoning``, ``ekf``, ``gtsam-batch``, ``gtsam-isam2`` or ``gtsam-imu``.
    extrinsics : (4, 4) array, optional
        Radar pose in the body frame ``T_br`` (radar to body); identity when None.
    initial_pose : (4, 4) array, optional
        Body-to-world pose at the first boundary ``tau_0``; identity when None.
    imu : ImuMeasurements, optional
        Body-frame IMU samples covering the boundaries; required by (and only used by) ``gtsam-imu``.
    robust : {"none", "huber", "cauchy"}
        Robust loss on the radar factors of the graph back ends (overrides ``config.robust``).
    config : FusionConfig, optional
        Priors and noise densities; defaults when None.

    Returns
    -------
    Trajectory
        ``N + 1`` body poses at the update boundaries (see :mod:`radar_odom.fusion.base`),
        with per-pose covariances. The inputs are not modified.

    Raises
    ------
    ConfigError
        If ``backend`` is unknown, ``imu`` is missing for ``gtsam-imu`` or given to another
        back end, or a pose or option is invalid.
    DataFormatError
        If the estimates are not EgoMotion with at least two strictly increasing finite times.
    EstimationError
        If no estimate is valid.
    """
    base = config or FusionConfig()
    if robust != base.robust:
        base = FusionConfig(**{**base.__dict__, "robust": robust})
    options: dict[str, Any] = {}
    if backend == "gtsam-imu":
        if imu is None:
            raise ConfigError("fuse: back end 'gtsam-imu' expected imu=ImuMeasurements, got None")
        options["imu"] = imu
    elif imu is not None:
        raise ConfigError(f"fuse: imu measurements are only used by 'gtsam-imu', got back end {backend!r}")
    fusion = make_backend(backend, initial_pose, base, **options)
    for step in make_steps(estimates, extrinsics, base.bridge_inflation, base.twist_prior_std):
        fusion.add(step)
    return fusion.trajectory()
