"""Timestamped body poses with optional per-pose covariance, and TUM-format file io.

A TUM trajectory file has one pose per line, ``t x y z qx qy qz qw`` (time [s], position
[m], unit quaternion with the scalar last), which ``evo_ape tum`` and ``evo_rpe tum`` read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from radar_odom.errors import DataFormatError
from radar_odom.motion import so3_log

__all__ = ["Trajectory", "pose_errors"]

_TUM_COLUMNS = 8


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A body trajectory: poses (body to world) at increasing times.

    The arrays are stored read-only; ``len()`` is N.

    Raises
    ------
    DataFormatError
        If the times are not (N,) strictly increasing or the other arrays do not match N.
    """

    times_s: NDArray[np.float64]
    """(N,) strictly increasing times [s]."""
    poses: NDArray[np.float64]
    """(N, 4, 4) body-to-world poses (translation [m])."""
    covariances: NDArray[np.float64] | None = None
    """(N, 6, 6) covariance of each pose's body-frame right perturbation ``T exp(delta^)``,
    ``delta`` ordered (translation [m], rotation [rad]) like our twists; None when the back
    end has none."""
    backend: str = ""
    """Name of the back end that produced it."""
    bridged: NDArray[np.bool_] | None = None
    """(N,) True for a pose reached over an interval without a valid radar estimate."""

    def __post_init__(self) -> None:
        times = np.array(self.times_s, dtype=np.float64)
        poses = np.array(self.poses, dtype=np.float64)
        n = times.size
        if times.ndim != 1 or n < 1 or np.any(np.diff(times) <= 0):
            raise DataFormatError(f"Trajectory.times_s: expected (N,) strictly increasing, got shape {times.shape}")
        if poses.shape != (n, 4, 4):
            raise DataFormatError(f"Trajectory.poses: expected ({n}, 4, 4), got {poses.shape}")
        arrays = [times, poses]
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "poses", poses)
        if self.covariances is not None:
            cov = np.array(self.covariances, dtype=np.float64)
            if cov.shape != (n, 6, 6):
                raise DataFormatError(f"Trajectory.covariances: expected ({n}, 6, 6), got {cov.shape}")
            arrays.append(cov)
            object.__setattr__(self, "covariances", cov)
        if self.bridged is not None:
            br = np.array(self.bridged, dtype=bool)
            if br.shape != (n,):
                raise DataFormatError(f"Trajectory.bridged: expected ({n},), got {br.shape}")
            arrays.append(br)
            object.__setattr__(self, "bridged", br)
        for arr in arrays:
            arr.setflags(write=False)

    def __len__(self) -> int:
        return int(self.times_s.size)

    @property
    def positions(self) -> NDArray[np.float64]:
        """(N, 3) body positions in the world frame [m]."""
        return self.poses[:, :3, 3]

    @property
    def rotations(self) -> NDArray[np.float64]:
        """(N, 3, 3) body-to-world rotations."""
        return self.poses[:, :3, :3]

    def to_tum(self, path: str | Path) -> Path:
        """Write the trajectory in TUM format (``t x y z qx qy qz qw`` per line); returns the path.

        Parameters
        ----------
        path : str or Path
            File to write (replaced atomically: written under a temporary name in its folder
            and renamed into place, so a failed write keeps an existing file); a ``#`` header
            line names the columns.

        Returns
        -------
        Path
            The path written. Covariances and ``bridged`` are not stored.

        Raises
        ------
        OutputError
            If the file cannot be written (missing folder, disk full, file-size limit).
        """
        from radar_odom.atomic import atomic_path

        path = Path(path)
        quat = Rotation.from_matrix(self.rotations).as_quat()  # (x, y, z, w), scalar last as TUM
        table = np.column_stack([self.times_s, self.positions, quat])
        with atomic_path(path) as tmp:
            np.savetxt(tmp, table, fmt="%.9f", header="t x y z qx qy qz qw")
        return path

    @classmethod
    def from_tum(cls, path: str | Path, backend: str = "") -> "Trajectory":
        """Read a TUM-format file (lines starting with ``#`` and blank lines are skipped).

        Parameters
        ----------
        path : str or Path
            TUM file: time [s], position [m], quaternion (qx, qy, qz, qw) per line,
            separated by white space.
        backend : str
            Stored as :attr:`backend`.

        Returns
        -------
        Trajectory
            Without covariances.

        Raises
        ------
        DataFormatError
            If the file is missing, a folder or unreadable, holds no pose, or a line does
            not have 8 columns, holds a value that is not a finite number (NaN, inf), a
            non-unit quaternion (tolerance 1e-3) or a time that does not increase. The
            message names the file, the line and the column.
        """
        path = Path(path)
        if path.is_dir():
            raise DataFormatError(f"{path}: is a folder, expected a TUM trajectory file")
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            raise DataFormatError(f"{path}: no such TUM trajectory file") from None
        except OSError as exc:
            raise DataFormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
        names = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
        rows: list[list[float]] = []
        line_numbers: list[int] = []
        for number, line in enumerate(text.splitlines(), start=1):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            if len(fields) != _TUM_COLUMNS:
                raise DataFormatError(
                    f"{path}, line {number}: expected {_TUM_COLUMNS} columns 't x y z qx qy qz qw', got {len(fields)}"
                )
            values = []
            for name, field_text in zip(names, fields):
                try:
                    value = float(field_text)
                except ValueError:
                    raise DataFormatError(
                        f"{path}, line {number}: column '{name}' must be a number, got {field_text[:40]!r}"
                    ) from None
                if not np.isfinite(value):
                    raise DataFormatError(f"{path}, line {number}: column '{name}' must be finite, got {field_text!r}")
                values.append(value)
            norm = float(np.linalg.norm(values[4:]))
            if abs(norm - 1) > 1e-3:
                raise DataFormatError(
                    f"{path}, line {number}: expected a unit quaternion (qx qy qz qw), got norm {norm:.4g}"
                )
            if rows and values[0] <= rows[-1][0]:
                raise DataFormatError(
                    f"{path}, line {number}: times must increase, got t = {values[0]!r} after "
                    f"t = {rows[-1][0]!r} on line {line_numbers[-1]}"
                )
            rows.append(values)
            line_numbers.append(number)
        if not rows:
            raise DataFormatError(f"{path}: expected at least one pose line 't x y z qx qy qz qw', got none")
        table = np.array(rows, dtype=np.float64)
        quat = table[:, 4:]
        poses = np.tile(np.eye(4), (table.shape[0], 1, 1))
        poses[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
        poses[:, :3, 3] = table[:, 1:4]
        return cls(table[:, 0], poses, backend=backend)


def pose_errors(estimate: Trajectory, truth_poses: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-pose position error [m] and rotation error [rad] against true poses at the same times.

    Parameters
    ----------
    estimate : Trajectory with N poses.
    truth_poses : (N, 4, 4) true body-to-world poses.

    Returns
    -------
    position_error_m : (N,) ``|p_est - p_true|``.
    rotation_error_rad : (N,) angle of ``R_true^T R_est``.

    Raises
    ------
    DataFormatError
        If ``truth_poses`` does not have the shape of ``estimate.poses``.
    """
    truth = np.asarray(truth_poses, dtype=np.float64)
    if truth.shape != estimate.poses.shape:
        raise DataFormatError(f"pose_errors: expected truth of shape {estimate.poses.shape}, got {truth.shape}")
    pos = np.linalg.norm(estimate.positions - truth[:, :3, 3], axis=1)
    rot = np.array(
        [np.linalg.norm(so3_log(t[:3, :3].T @ e[:3, :3])) for t, e in zip(truth, estimate.poses)]
    )
    return pos, rot
