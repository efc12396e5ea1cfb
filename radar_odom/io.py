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
from radar_odom.atomic import atomic_path
from radar_odom.errors import ConfigError, DataFormatError, RadarOdomError
from radar_odom.frame import Frame, Truth
from radar_odom.radar import RadarConfig

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "MAX_CUBE_BYTES", "save_frame", "load_frame"]

FORMAT_NAME = "radar_odom.frame"
FORMAT_VERSION = 1
_RADAR_ATTRS = ("carrier_hz", "slope_hz_per_s", "sample_rate_hz", "pri_s", "beat_sign")


def save_frame(path: str | os.PathLike[str], frame: Frame) -> Path:
    """Write a frame to an HDF5 file in format v1 (replacing it atomically).

    The file is written under a temporary name in the same folder and renamed into place
    (:func:`radar_odom.atomic.atomic_path`): a failed write (disk full, file-size limit)
    leaves an existing file as it was.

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
        If the folder does not exist.
    OutputError
        If the file cannot be written; the message names it and the system's reason.
    """
    import h5py

    path = Path(path)
    if not path.parent.is_dir():
        raise DataFormatError(f"{path}: cannot write, folder {path.parent} does not exist")
    with atomic_path(path) as tmp:
        try:
            _write_frame(h5py.File(tmp, "w"), frame)
        except RuntimeError as exc:  # h5py's close after a failed write: report the write's OSError
            cause = exc.__context__
            if isinstance(cause, OSError):
                raise cause from None
            raise OSError(f"HDF5 write failed ({exc})") from None
    return path


def _write_frame(f, frame: Frame) -> None:  # type: ignore[no-untyped-def]
    """The datasets and attributes of format v1, into an open, empty HDF5 file (closed after)."""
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


def load_frame(path: str | os.PathLike[str], *, max_cube_bytes: int | None = None) -> Frame:
    """Read a format-v1 frame file, checking every field before the cube is read.

    Parameters
    ----------
    path : str or path-like
        HDF5 file in the layout of the module docstring.
    max_cube_bytes : int, optional
        Memory budget for the cube [bytes], as stored and as complex64 in memory; default
        :data:`MAX_CUBE_BYTES` (2 GiB). A file declaring a larger cube is refused before
        anything is allocated.

    Returns
    -------
    Frame
        Cube as complex64 (n_virtual, n_chirps, n_samples); the array is built with
        :meth:`~radar_odom.array.ArrayGeometry.from_virtual` (no ``grid_shape``).

    Raises
    ------
    DataFormatError
        The file is missing, not HDF5 or damaged; a field is missing or has a wrong shape,
        type or range (attributes must be real finite scalars, ``format_version`` the
        integer 1, ``beat_sign`` exactly -1 or +1); the radar configuration or the array is
        implausible (see :class:`~radar_odom.radar.RadarConfig`,
        :class:`~radar_odom.array.ArrayGeometry`); the cube declares more bytes than the
        file holds or than ``max_cube_bytes``. The message names the file and the field,
        what was expected and what was found. No other exception escapes (a damaged file
        that the HDF5 library cannot parse is reported as a DataFormatError too).

    Notes
    -----
    Non-finite samples in the cube are not an error here: they make the estimators return
    an invalid result with a reason.
    """
    import h5py

    budget = MAX_CUBE_BYTES if max_cube_bytes is None else max_cube_bytes
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
        raise ConfigError(f"load_frame: max_cube_bytes must be a positive integer, got {max_cube_bytes!r}")
    path = Path(path)
    if path.is_dir():
        raise DataFormatError(f"{path}: is a folder, expected a frame file")
    if not path.is_file():
        raise DataFormatError(f"{path}: no such frame file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DataFormatError(f"{path}: not an HDF5 file ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - a damaged file can fail in many ways inside h5py
        raise DataFormatError(f"{path}: not a readable HDF5 file ({type(exc).__name__}: {exc})") from None
    try:
        with f:
            return _read_frame(f, path, int(budget))
    except RadarOdomError:
        raise
    except Exception as exc:  # noqa: BLE001 - the HDF5 library's errors on a damaged file
        raise DataFormatError(f"{path}: damaged frame file, cannot be read ({type(exc).__name__}: {exc})") from None


def _read_frame(f, path: Path, budget: int) -> Frame:  # type: ignore[no-untyped-def]
    """:func:`load_frame` on an open file."""
    name = f.attrs.get("format", FORMAT_NAME)
    if isinstance(name, bytes):
        name = name.decode("utf-8", "replace")
    if not isinstance(name, str) or name != FORMAT_NAME:
        raise DataFormatError(f"{path}: attribute 'format' must be {FORMAT_NAME!r}, got {_show(name)}")
    version = _integer_attr(f.attrs, path, "format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise DataFormatError(
            f"{path}: attribute 'format_version' must be {FORMAT_VERSION} (the only supported version), got {version}"
        )
    start = _real_attr(f.attrs, path, "start_time_s", 0.0)
    cube_ds = _dataset(f, path, "cube")
    if cube_ds.ndim != 3 or not np.issubdtype(cube_ds.dtype, np.complexfloating):
        raise DataFormatError(
            f"{path}: field 'cube' must be complex (n_virtual, n_chirps, n_samples), "
            f"got {cube_ds.dtype} {cube_ds.shape}"
        )
    n_v, n_l, n_b = (int(x) for x in cube_ds.shape)
    if min(n_v, n_l, n_b) < 1:
        raise DataFormatError(f"{path}: field 'cube' must have no empty dimension, got shape {cube_ds.shape}")
    _check_size(cube_ds, path, "cube", budget)
    radar_group = _group(f, path, "radar")
    attrs: dict[str, float] = {}
    for name in _RADAR_ATTRS:
        if name not in radar_group.attrs:
            raise DataFormatError(f"{path}: attribute 'radar/{name}' is missing")
        attrs[name] = _real_attr(radar_group.attrs, path, name, None, group="radar")
    if attrs["beat_sign"] not in (-1.0, 1.0):
        raise DataFormatError(f"{path}: attribute 'radar/beat_sign' must be -1 or +1, got {attrs['beat_sign']!r}")
    default_period = n_l * attrs["pri_s"]
    period = _real_attr(radar_group.attrs, path, "frame_period_s", default_period, group="radar")
    try:
        radar = RadarConfig(
            carrier_hz=attrs["carrier_hz"],
            slope_hz_per_s=attrs["slope_hz_per_s"],
            sample_rate_hz=attrs["sample_rate_hz"],
            n_samples=n_b,
            pri_s=attrs["pri_s"],
            n_chirps=n_l,
            frame_period_s=period,
            beat_sign=int(attrs["beat_sign"]),  # type: ignore[arg-type]
        )
    except ConfigError as exc:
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
    try:
        cube = cube_ds[()].astype(np.complex64, copy=False)
    except MemoryError:
        raise DataFormatError(
            f"{path}: field 'cube' of {_bytes(n_v * n_l * n_b * 8)} does not fit in memory"
        ) from None
    return Frame(cube, radar, array, start, truth)


MAX_CUBE_BYTES = 2 * 1024**3
"""Default memory budget of :func:`load_frame` for one cube [bytes] (2 GiB; the Table I cube
of 64 channels is 67 MB, a 16 x 16 array's 268 MB)."""


def _show(value: object) -> str:
    """A short description of an attribute value for messages: its repr and its type."""
    if isinstance(value, np.ndarray):
        text = np.array2string(value.ravel()[:6], separator=", ", threshold=6)
        return f"{text} (an array of shape {value.shape})"
    text = repr(value.decode("utf-8", "replace") if isinstance(value, bytes) else value)
    if len(text) > 60:
        text = text[:57] + "..."
    kind = "a string" if isinstance(value, (str, bytes)) else type(value).__name__
    return f"{text} ({kind})"


def _scalar(value: object) -> object:
    """A numpy 0-d array or 1-element array from h5py as its scalar; anything else unchanged."""
    if isinstance(value, np.ndarray) and value.shape == ():
        return value[()]
    return value


def _real_attr(attrs, path: Path, name: str, default: float | None, group: str = "") -> float:  # type: ignore[no-untyped-def]
    """Attribute ``name`` as a finite real number (``default`` when absent)."""
    field = f"{group}/{name}" if group else name
    if name not in attrs:
        if default is None:
            raise DataFormatError(f"{path}: attribute '{field}' is missing")
        return float(default)
    value = _scalar(attrs[name])
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise DataFormatError(f"{path}: attribute '{field}' must be a real number, got {_show(value)}")
    number = float(value)
    if not np.isfinite(number):
        raise DataFormatError(f"{path}: attribute '{field}' must be finite, got {number!r}")
    return number


def _integer_attr(attrs, path: Path, name: str, default: int) -> int:  # type: ignore[no-untyped-def]
    """Attribute ``name`` as an integer (an integral float is accepted)."""
    if name not in attrs:
        return default
    value = _scalar(attrs[name])
    if isinstance(value, (np.floating, float)) and np.isfinite(value) and float(value).is_integer():
        return int(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise DataFormatError(f"{path}: attribute '{name}' must be an integer (expected {default}), got {_show(value)}")
    return int(value)


def _bytes(n: float) -> str:
    """Human-readable byte count."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def _check_size(ds, path: Path, field: str, budget: int) -> None:  # type: ignore[no-untyped-def]
    """Refuse a dataset larger than the memory budget, or whose data the file cannot hold."""
    n = int(np.prod(ds.shape, dtype=np.float64))
    stored = n * ds.dtype.itemsize
    in_memory = n * np.dtype(np.complex64).itemsize
    if max(stored, in_memory) > budget:
        raise DataFormatError(
            f"{path}: field '{field}' declares shape {ds.shape} ({_bytes(max(stored, in_memory))}), "
            f"more than the memory budget of {_bytes(budget)} (load_frame max_cube_bytes)"
        )
    file_size = path.stat().st_size
    if ds.compression is None and not ds.id.get_create_plist().get_nfilters():
        allocated = int(ds.id.get_storage_size())
        if allocated < stored or stored > file_size:
            raise DataFormatError(
                f"{path}: field '{field}' declares shape {ds.shape} {ds.dtype} ({_bytes(stored)}), but the "
                f"file of {_bytes(file_size)} holds {_bytes(min(allocated, file_size))} of its data "
                "(truncated or damaged file)"
            )
    elif ds.id.get_storage_size() > file_size:
        raise DataFormatError(
            f"{path}: field '{field}' claims {_bytes(ds.id.get_storage_size())} of compressed data, "
            f"more than the file's {_bytes(file_size)} (truncated or damaged file)"
        )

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
