"""One radar frame: the raw cube with everything needed to interpret it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from radar_odom.array import ArrayGeometry
from radar_odom.errors import DataFormatError
from radar_odom.radar import RadarConfig

__all__ = ["Truth", "Frame"]


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground-truth motion of the radar over a frame, in its own frame.

    Raises
    ------
    DataFormatError
        If a vector does not have shape (3,).
    """

    velocity_mps: NDArray[np.float64]
    """(3,) velocity [m/s]."""
    angular_velocity_radps: NDArray[np.float64]
    """(3,) angular velocity about x, y, z (pitch, roll, yaw rate) [rad/s]."""

    def __post_init__(self) -> None:
        for name in ("velocity_mps", "angular_velocity_radps"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != (3,):
                raise DataFormatError(f"Truth.{name} must have shape (3,), got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


@dataclass(frozen=True, eq=False)
class Frame:
    """A raw FMCW frame: cube (n_virtual, n_chirps, n_samples) plus radar and array.

    ``radar.n_chirps`` and ``radar.n_samples`` equal the cube's dimensions, and
    ``array.n_virtual`` its first dimension.

    Raises
    ------
    DataFormatError
        If the cube is not a complex 3-D array of shape
        ``(array.n_virtual, radar.n_chirps, radar.n_samples)``.
    """

    cube: NDArray[np.complex64]
    """(n_virtual, n_chirps, n_samples) complex baseband samples."""
    radar: RadarConfig
    """Chirp and sampling parameters."""
    array: ArrayGeometry
    """Virtual array, in the cube's channel order."""
    start_time_s: float = 0.0
    """Time of the first chirp of the frame [s]."""
    truth: Truth | None = None
    """Ground-truth motion, when known."""

    def __post_init__(self) -> None:
        cube = np.asarray(self.cube)
        if cube.ndim != 3:
            raise DataFormatError(f"Frame.cube must be (n_virtual, n_chirps, n_samples), got shape {cube.shape}")
        if not np.iscomplexobj(cube):
            raise DataFormatError(f"Frame.cube must be complex, got dtype {cube.dtype}")
        expected = (self.array.n_virtual, self.radar.n_chirps, self.radar.n_samples)
        if cube.shape != expected:
            raise DataFormatError(
                f"Frame.cube shape {cube.shape} does not match (n_virtual, n_chirps, n_samples) = {expected} "
                "of its array and radar configuration"
            )
        object.__setattr__(self, "cube", cube)

    @property
    def chirp_times_s(self) -> NDArray[np.float64]:
        """(n_chirps,) start time of each chirp period [s]."""
        return self.start_time_s + np.arange(self.radar.n_chirps) * self.radar.pri_s
