"""Rigid motion of the radar: SO(3)/SE(3) exponential and logarithm, constant-twist motion
within a frame, and piecewise-constant-twist trajectories.

Conventions
-----------
A pose is a 4 x 4 homogeneous matrix ``T = [[R, p], [0, 1]]`` mapping radar-frame
coordinates to world coordinates. A twist is the body twist ``(v, omega)`` in the radar
frame: ``v`` the radar's velocity [m/s] and ``omega`` its angular velocity [rad/s], both
expressed in its own axes. With a constant twist the pose is ``T(t) = T0 exp(t [v, omega]^)``,
so the body velocity stays ``v`` while the radar turns. ``omega = (w_x, w_y, w_z)`` are the
paper's pitch, roll and yaw rates (rotation about x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from radar_odom.errors import ConfigError

__all__ = [
    "hat",
    "so3_exp",
    "so3_log",
    "so3_right_jacobian",
    "se3_exp",
    "se3_log",
    "euler_to_rotation",
    "rotation_to_euler",
    "ConstantTwistMotion",
    "PiecewiseTwistTrajectory",
]

_SMALL_ANGLE_RAD = 1e-6


def hat(w: ArrayLike) -> NDArray[np.float64]:
    """Skew-symmetric matrix ``[w]_x`` of a 3-vector, so that ``hat(w) @ x == cross(w, x)``.

    Parameters
    ----------
    w : (3,) array
        Any 3-vector (a rotation vector [rad] or an angular velocity [rad/s]).

    Returns
    -------
    (3, 3) array
        ``[[0, -w_z, w_y], [w_z, 0, -w_x], [-w_y, w_x, 0]]``, in the unit of ``w``.
    """
    x, y, z = np.asarray(w, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _so3_coefficients(theta: float) -> tuple[float, float, float]:
    """Coefficients A = sin/t, B = (1 - cos)/t^2, C = (t - sin)/t^3, with series near 0."""
    if theta < _SMALL_ANGLE_RAD:
        t2 = theta * theta
        return 1 - t2 / 6, 0.5 - t2 / 24, 1 / 6 - t2 / 120
    return (
        np.sin(theta) / theta,
        (1 - np.cos(theta)) / theta**2,
        (theta - np.sin(theta)) / theta**3,
    )


def so3_exp(w: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix ``exp([w]_x)`` of a rotation vector ``w`` [rad] (Rodrigues).

    Parameters
    ----------
    w : (3,) array
        Rotation vector: axis times angle [rad].

    Returns
    -------
    (3, 3) array
        Rotation matrix ``I + sin(t)/t [w]_x + (1 - cos(t))/t^2 [w]_x^2``, ``t = |w|``
        (series expansion near ``t = 0``).
    """
    w = np.asarray(w, dtype=np.float64)
    a, b, _ = _so3_coefficients(float(np.linalg.norm(w)))
    k = hat(w)
    return np.eye(3) + a * k + b * (k @ k)


def so3_log(rotation: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector [rad] of a rotation matrix (inverse of :func:`so3_exp`).

    Parameters
    ----------
    rotation : (3, 3) array
        Rotation matrix.

    Returns
    -------
    (3,) array
        Rotation vector ``w`` with ``|w|`` in [0, pi] [rad], such that ``so3_exp(w) == rotation``.
    """
    r = np.asarray(rotation, dtype=np.float64)
    cos_theta = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    theta = float(np.arccos(cos_theta))
    vee = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < _SMALL_ANGLE_RAD:
        return vee / 2
    if np.pi - theta < 1e-4:
        # Near pi: axis from the symmetric part, sign from the skew part.
        b = (r + np.eye(3)) / 2
        axis = np.sqrt(np.clip(np.diag(b), 0.0, None))
        k = int(np.argmax(axis))
        axis = b[k] / axis[k]
        axis /= np.linalg.norm(axis)
        if vee @ axis < 0:
            axis = -axis
        return theta * axis
    return theta / (2 * np.sin(theta)) * vee


def so3_right_jacobian(phi: ArrayLike) -> NDArray[np.float64]:
    """(3, 3) right Jacobian of the SO(3) exponential.

    Parameters
    ----------
    phi : (3,) array
        Rotation vector [rad].

    Returns
    -------
    (3, 3) array
        ``J_r(phi)`` with ``Exp(phi + d) ~= Exp(phi) Exp(J_r(phi) d)``.

    Notes
    -----
    ``J_r = I - B [phi]_x + C [phi]_x^2`` with ``B = (1 - cos t) / t^2``,
    ``C = (t - sin t) / t^3``, ``t = |phi|`` (Sola 2017, Eq. 183), series near ``t = 0``.
    """
    w = np.asarray(phi, dtype=np.float64)
    _, b, c = _so3_coefficients(float(np.linalg.norm(w)))
    k = hat(w)
    return np.eye(3) - b * k + c * (k @ k)


def se3_exp(twist: ArrayLike) -> NDArray[np.float64]:
    """Pose ``exp([v, omega]^)`` of a twist ``(v_x, v_y, v_z, w_x, w_y, w_z)`` (4 x 4).

    Parameters
    ----------
    twist : (6,) array
        ``(v, omega)``: translation part [m] and rotation vector [rad], i.e. a body twist
        [m/s, rad/s] multiplied by a duration [s].

    Returns
    -------
    (4, 4) array
        Homogeneous pose ``[[R, V v], [0, 1]]`` with ``R = so3_exp(omega)``; the translation
        [m] is in the frame at the start of the motion.

    Raises
    ------
    ConfigError
        If ``twist`` does not have shape (6,).
    """
    xi = np.asarray(twist, dtype=np.float64)
    if xi.shape != (6,):
        raise ConfigError(f"se3_exp: twist must have shape (6,), got {xi.shape}")
    v, w = xi[:3], xi[3:]
    a, b, c = _so3_coefficients(float(np.linalg.norm(w)))
    k = hat(w)
    k2 = k @ k
    out = np.eye(4)
    out[:3, :3] = np.eye(3) + a * k + b * k2
    out[:3, 3] = (np.eye(3) + b * k + c * k2) @ v
    return out


def se3_log(pose: ArrayLike) -> NDArray[np.float64]:
    """Twist ``(v, omega)`` of a 4 x 4 pose (inverse of :func:`se3_exp`).

    Parameters
    ----------
    pose : (4, 4) array
        Homogeneous pose ``[[R, p], [0, 1]]``, ``p`` in [m].

    Returns
    -------
    (6,) array
        ``(v, omega)``: translation part [m] and rotation vector [rad] with
        ``se3_exp(twist) == pose``; divide by a duration to get a body twist [m/s, rad/s].
    """
    t = np.asarray(pose, dtype=np.float64)
    w = so3_log(t[:3, :3])
    theta = float(np.linalg.norm(w))
    k = hat(w)
    if theta < _SMALL_ANGLE_RAD:
        v_inv = np.eye(3) - k / 2 + (k @ k) / 12
    else:
        a, b, _ = _so3_coefficients(theta)
        v_inv = np.eye(3) - k / 2 + (1 - a / (2 * b)) / theta**2 * (k @ k)
    return np.concatenate([v_inv @ t[:3, 3], w])


def euler_to_rotation(pitch_rad: float, roll_rad: float, yaw_rad: float) -> NDArray[np.float64]:
    """``R = Rz(yaw) Ry(roll) Rx(pitch)`` (paper Eq. 8: pitch about x, roll about y, yaw about z).

    Parameters
    ----------
    pitch_rad, roll_rad, yaw_rad : float
        Rotation angles about the radar's x, y and z axes [rad].

    Returns
    -------
    (3, 3) array
        Rotation matrix (Eq. 8); :func:`rotation_to_euler` inverts it (Eq. 29).
    """
    cx, sx = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(roll_rad), np.sin(roll_rad)
    cz, sz = np.cos(yaw_rad), np.sin(yaw_rad)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_to_euler(rotation: ArrayLike) -> NDArray[np.float64]:
    """(pitch, roll, yaw) [rad] of ``R = Rz(yaw) Ry(roll) Rx(pitch)`` (paper Eq. 29).

    Parameters
    ----------
    rotation : (3, 3) array
        Rotation matrix composed as in Eq. 8.

    Returns
    -------
    (3,) array
        ``(pitch, roll, yaw)`` [rad]: ``pitch = atan2(R32, R33)``,
        ``roll = atan2(-R31, sqrt(R11^2 + R21^2))``, ``yaw = atan2(R21, R11)`` (Eq. 29);
        roll in [-pi/2, pi/2], pitch and yaw in (-pi, pi].
    """
    r = np.asarray(rotation, dtype=np.float64)
    pitch = np.arctan2(r[2, 1], r[2, 2])
    roll = np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0]))
    yaw = np.arctan2(r[1, 0], r[0, 0])
    return np.array([pitch, roll, yaw])


def _as_vector3(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be a finite 3-vector, got {value!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ConstantTwistMotion:
    """The radar moving with a constant body twist from pose ``pose0`` at time ``t0_s``.

    The pose at time t is ``pose0 @ se3_exp((t - t0_s) * twist)``. The vectors are stored
    read-only.

    Raises
    ------
    ConfigError
        If a velocity is not a finite 3-vector or ``pose0`` is not 4 x 4.
    """

    velocity_mps: NDArray[np.float64]
    """(3,) radar velocity in its own frame [m/s]."""
    angular_velocity_radps: NDArray[np.float64]
    """(3,) angular velocity (w_x, w_y, w_z) = (pitch, roll, yaw rate) in its own frame [rad/s]."""
    pose0: NDArray[np.float64] | None = None
    """4 x 4 pose at ``t0_s`` (radar to world); identity when None."""
    t0_s: float = 0.0
    """Time of ``pose0`` [s]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity_mps", _as_vector3("velocity_mps", self.velocity_mps))
        object.__setattr__(
            self, "angular_velocity_radps", _as_vector3("angular_velocity_radps", self.angular_velocity_radps)
        )
        pose = np.eye(4) if self.pose0 is None else np.array(self.pose0, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ConfigError(f"ConstantTwistMotion.pose0 must be 4 x 4, got {pose.shape}")
        pose.setflags(write=False)
        object.__setattr__(self, "pose0", pose)

    @property
    def twist(self) -> NDArray[np.float64]:
        """(6,) body twist (v [m/s], omega [rad/s])."""
        return np.concatenate([self.velocity_mps, self.angular_velocity_radps])

    def poses(self, times_s: ArrayLike) -> NDArray[np.float64]:
        """(n, 4, 4) radar-to-world poses at the given times [s] (exact SE(3) exponential).

        Parameters
        ----------
        times_s : float or (n,) array
            Absolute times [s] (not relative to ``t0_s``); any times, before ``t0_s`` too.

        Returns
        -------
        (n, 4, 4) array
            ``pose0 @ se3_exp((t - t0_s) * twist)`` for each time, translations in [m].
        """
        t = np.atleast_1d(np.asarray(times_s, dtype=np.float64)) - self.t0_s
        return _constant_twist_poses(self.pose0, self.twist, t)


def _constant_twist_poses(
    pose0: NDArray[np.float64], twist: NDArray[np.float64], dt: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Vectorised ``pose0 @ exp(dt * twist)`` for many ``dt`` (n, 4, 4)."""
    v, w = twist[:3], twist[3:]
    theta = np.linalg.norm(w) * np.abs(dt)
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1 - theta**2 / 6, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24, (1 - np.cos(safe)) / safe**2)
    c = np.where(small, 1 / 6 - theta**2 / 120, (safe - np.sin(safe)) / safe**3)
    k = hat(w)
    k2 = k @ k
    dt3 = dt[:, None, None]
    rot = np.eye(3) + a[:, None, None] * k * dt3 + b[:, None, None] * k2 * dt3**2
    vmat = np.eye(3) + b[:, None, None] * k * dt3 + c[:, None, None] * k2 * dt3**2
    rel = np.zeros((dt.size, 4, 4))
    rel[:, :3, :3] = rot
    rel[:, :3, 3] = (vmat @ v) * dt[:, None]
    rel[:, 3, 3] = 1.0
    return pose0 @ rel


@dataclass(frozen=True, eq=False)
class PiecewiseTwistTrajectory:
    """A trajectory with a constant body twist between consecutive knot times.

    The ground truth of a multi-frame drive: segment k runs from ``times_s[k]`` to
    ``times_s[k + 1]`` with twist ``twists[k]``, starting from ``pose0`` at ``times_s[0]``.
    The arrays are stored read-only.

    Raises
    ------
    ConfigError
        If ``times_s`` is not strictly increasing with at least two entries, or ``twists``
        is not (n, 6).
    """

    times_s: NDArray[np.float64]
    """(n + 1,) strictly increasing knot times [s]."""
    twists: NDArray[np.float64]
    """(n, 6) body twists (v [m/s], omega [rad/s]) of the segments."""
    pose0: NDArray[np.float64] | None = None
    """4 x 4 pose at ``times_s[0]``; identity when None."""

    def __post_init__(self) -> None:
        times = np.array(self.times_s, dtype=np.float64)
        twists = np.array(self.twists, dtype=np.float64)
        if times.ndim != 1 or times.size < 2 or np.any(np.diff(times) <= 0):
            raise ConfigError("PiecewiseTwistTrajectory.times_s must be strictly increasing with >= 2 entries")
        if twists.shape != (times.size - 1, 6):
            raise ConfigError(
                f"PiecewiseTwistTrajectory.twists must have shape ({times.size - 1}, 6), got {twists.shape}"
            )
        pose0 = np.eye(4) if self.pose0 is None else np.array(self.pose0, dtype=np.float64)
        knots = np.empty((times.size, 4, 4))
        knots[0] = pose0
        for k in range(twists.shape[0]):
            knots[k + 1] = knots[k] @ se3_exp(twists[k] * (times[k + 1] - times[k]))
        for arr in (times, twists, pose0, knots):
            arr.setflags(write=False)
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "twists", twists)
        object.__setattr__(self, "pose0", pose0)
        object.__setattr__(self, "_knots", knots)

    @property
    def knot_poses(self) -> NDArray[np.float64]:
        """(n + 1, 4, 4) radar-to-world poses at the knot times (translation [m])."""
        return self._knots  # type: ignore[attr-defined]

    def segment_index(self, t_s: ArrayLike) -> NDArray[np.intp]:
        """Index of the segment holding each time (clamped to the first and last segment).

        Parameters
        ----------
        t_s : float or (m,) array
            Times [s].

        Returns
        -------
        (m,) int array
            ``k`` with ``times_s[k] <= t < times_s[k + 1]``; times before the first knot give 0,
            times at or after the last knot give ``n - 1``.
        """
        idx = np.searchsorted(self.times_s, np.atleast_1d(t_s), side="right") - 1
        return np.clip(idx, 0, self.twists.shape[0] - 1)

    def motion(self, k: int) -> ConstantTwistMotion:
        """Segment ``k`` as a :class:`ConstantTwistMotion`.

        Parameters
        ----------
        k : int
            Segment index, 0 <= k < n (negative indices count from the end, as numpy's).

        Returns
        -------
        ConstantTwistMotion
            Twist ``twists[k]`` from pose ``knot_poses[k]`` at time ``times_s[k]`` [s].
        """
        return ConstantTwistMotion(
            self.twists[k, :3], self.twists[k, 3:], self.knot_poses[k], float(self.times_s[k])
        )

    def poses(self, times_s: ArrayLike) -> NDArray[np.float64]:
        """(m, 4, 4) poses at arbitrary times (extrapolated with the end twists outside).

        Parameters
        ----------
        times_s : float or (m,) array
            Times [s].

        Returns
        -------
        (m, 4, 4) array
            Radar-to-world poses (translation [m]); before ``times_s[0]`` and after
            ``times_s[-1]`` the first and last segment's twist is extrapolated.
        """
        t = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
        seg = self.segment_index(t)
        out = np.empty((t.size, 4, 4))
        for k in np.unique(seg):
            sel = seg == k
            out[sel] = _constant_twist_poses(self.knot_poses[k], self.twists[k], t[sel] - self.times_s[k])
        return out

    def twist_at(self, times_s: ArrayLike) -> NDArray[np.float64]:
        """(m, 6) body twist at the given times.

        Parameters
        ----------
        times_s : float or (m,) array
            Times [s].

        Returns
        -------
        (m, 6) array
            Twist ``(v [m/s], omega [rad/s])`` of the segment holding each time (see
            :meth:`segment_index`).
        """
        return self.twists[self.segment_index(times_s)]
