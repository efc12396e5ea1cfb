"""Frame files, format v1: how raw frames, simulated or the user's own, are stored.

Layout (HDF5)::

    /cube                          complex64 (n_virtual, n_chirps, n_samples)
    /radar        attributes       carrier_hz, slope_hz_per_s, sample_rate_hz, pri_s, beat_sign
                                   (optional: frame_period_s, default n_chirps * pri_s)
    /radar/element_positions_m     float64 (n_virtual, 3), radar frame (x boresight, y left, z up)
    /radar/channel_time_offsets_s  float64 (n_virtual,), optional (TDM slot of each channel)
    /truth/velocity_mps            float64 (3,), optional
    /truth/angular_velocity_radps  float64 (3,), optional (rates about x, y, z)
    root attributes                format = "radar_odom.frame", format_version = 1,
                                   start_time_s (optional, default 0)

``n_chirps`` and ``n_samples`` are the cube's dimensions. Transmitter and receiver
positions are not stored: the file keeps the virtual array, which is all the estimators use.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from radar_odom.array import ArrayGeometry
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.frame import Frame, Truth
from radar_odom.radar import RadarConfig

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "save_frame", "load_frame"]

FORMAT_NAME = "radar_odom.frame"
FORMAT_VERSION = 1
_RADAR_ATTRS = ("carrier_hz", "slope_hz_per_s", "sample_rate_hz", "pri_s", "beat_sign")


def save_frame(path: str | os.PathLike[str], frame: Frame) -> Path:
    """Write a frame to an HDF5 file in format v1 (overwriting it).

    Parameters
    ----------
    path : str or path-like
        File to write; its folder must exist.
    frame : Frame
        The frame; its cube is stored as complex64 (n_virtual, n_chirps, n_samples), the
        array as virtual element positions [m] (and channel time offsets [s] when non-zero).

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    DataFormatError
        If the folder does not exist or the file cannot be opened for writing.
    """
    import h5py

    path = Path(path)
    if not path.parent.is_dir():
        raise DataFormatError(f"{path}: cannot write, folder {path.parent} does not exist")
    try:
        f = h5py.File(path, "w")
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot write ({exc})") from None
    with f:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["start_time_s"] = float(frame.start_time_s)
        f.create_dataset("cube", data=np.asarray(frame.cube, dtype=np.complex64))
        radar = f.create_group("radar")
        for name in _RADAR_ATTRS:
            radar.attrs[name] = getattr(frame.radar, name)
        radar.attrs["frame_period_s"] = frame.radar.frame_period_s
        radar.create_dataset("element_positions_m", data=frame.array.element_positions_m)
        if frame.array.is_tdm or np.any(frame.array.channel_time_offsets_s):
            radar.create_dataset("channel_time_offsets_s", data=frame.array.channel_time_offsets_s)
        if frame.truth is not None:
            truth = f.create_group("truth")
            truth.create_dataset("velocity_mps", data=frame.truth.velocity_mps)
            truth.create_dataset("angular_velocity_radps", data=frame.truth.angular_velocity_radps)
    return path


def load_frame(path: str | os.PathLike[str]) -> Frame:
    """Read a format-v1 frame file.

    Parameters
    ----------
    path : str or path-like
        HDF5 file in the layout of the module docstring.

    Returns
    -------
    Frame
        Cube as complex64 (n_virtual, n_chirps, n_samples); the array is built with
        :meth:`~radar_odom.array.ArrayGeometry.from_virtual` (no ``grid_shape``).

    Raises
    ------
    DataFormatError
        The file is missing, not HDF5, or a field is missing or has a wrong shape or type;
        the message names the file and the field.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"{path}: no such frame file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DataFormatError(f"{path}: not an HDF5 file ({exc})") from None
    with f:
        version = f.attrs.get("format_version", FORMAT_VERSION)
        if int(version) != FORMAT_VERSION:
            raise DataFormatError(f"{path}: format_version {version} is not supported (expected {FORMAT_VERSION})")
        cube_ds = _dataset(f, path, "cube")
        if cube_ds.ndim != 3 or not np.issubdtype(cube_ds.dtype, np.complexfloating):
            raise DataFormatError(
                f"{path}: field 'cube' must be complex (n_virtual, n_chirps, n_samples), "
                f"got {cube_ds.dtype} {cube_ds.shape}"
            )
        n_v, n_l, n_b = cube_ds.shape
        radar_group = _group(f, path, "radar")
        attrs = {}
        for name in _RADAR_ATTRS:
            if name not in radar_group.attrs:
                raise DataFormatError(f"{path}: attribute 'radar/{name}' is missing")
            attrs[name] = radar_group.attrs[name]
        try:
            radar = RadarConfig(
                carrier_hz=float(attrs["carrier_hz"]),
                slope_hz_per_s=float(attrs["slope_hz_per_s"]),
                sample_rate_hz=float(attrs["sample_rate_hz"]),
                n_samples=int(n_b),
                pri_s=float(attrs["pri_s"]),
                n_chirps=int(n_l),
                frame_period_s=float(radar_group.attrs.get("frame_period_s", n_l * float(attrs["pri_s"]))),
                beat_sign=int(attrs["beat_sign"]),  # type: ignore[arg-type]
            )
        except (ConfigError, TypeError, ValueError) as exc:
            raise DataFormatError(f"{path}: group 'radar' holds an impossible configuration: {exc}") from None
        positions = _array(radar_group, path, "radar/element_positions_m", "element_positions_m", (n_v, 3))
        offsets = None
        if "channel_time_offsets_s" in radar_group:
            offsets = _array(radar_group, path, "radar/channel_time_offsets_s", "channel_time_offsets_s", (n_v,))
        try:
            array = ArrayGeometry.from_virtual(positions, offsets)
        except ConfigError as exc:
            raise DataFormatError(f"{path}: group 'radar' holds an impossible array: {exc}") from None
        truth = None
        if "truth" in f:
            group = _group(f, path, "truth")
            truth = Truth(
                _array(group, path, "truth/velocity_mps", "velocity_mps", (3,)),
                _array(group, path, "truth/angular_velocity_radps", "angular_velocity_radps", (3,)),
            )
        cube = cube_ds[()].astype(np.complex64, copy=False)
        start = float(f.attrs.get("start_time_s", 0.0))
    return Frame(cube, radar, array, start, truth)


def _dataset(parent, path: Path, name: str):  # type: ignore[no-untyped-def]
    import h5py

    if name not in parent or not isinstance(parent[name], h5py.Dataset):
        raise DataFormatError(f"{path}: dataset '{name}' is missing")
    return parent[name]


def _group(parent, path: Path, name: str):  # type: ignore[no-untyped-def]
    import h5py

    if name not in parent or not isinstance(parent[name], h5py.Group):
        raise DataFormatError(f"{path}: group '{name}' is missing")
    return parent[name]


def _array(parent, path: Path, field: str, name: str, shape: tuple[int, ...]) -> np.ndarray:  # type: ignore[no-untyped-def]
    ds = _dataset(parent, path, name) if name in parent else None
    if ds is None:
        raise DataFormatError(f"{path}: dataset '{field}' is missing")
    if ds.shape != shape or not np.issubdtype(ds.dtype, np.number) or np.issubdtype(ds.dtype, np.complexfloating):
        raise DataFormatError(f"{path}: dataset '{field}' must be real {shape}, got {ds.dtype} {ds.shape}")
    arr = ds[()].astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise DataFormatError(f"{path}: dataset '{field}' holds non-finite values")
    return arr
