"""A cache of chunk results that stores data, never code.

:func:`radar_odom.evaluate.evaluate` with ``cache_dir`` keeps the estimates of each chunk of
frames (:class:`~radar_odom.evaluate.ChunkResult`) in a folder and reuses them on the next
call, so a rerun with other fusion settings, or after an interruption, simulates only what
is missing. An entry is one file, ``chunk-<key>.npz``: a NumPy ``.npz`` archive of plain
numeric arrays and one UTF-8 JSON document (stored as a ``uint8`` array under ``meta``),
written atomically (:mod:`radar_odom.atomic`). It is read with ``allow_pickle=False`` and
JSON, so nothing read from disk is ever executed: a crafted entry can at worst be a miss.

Layout of an entry (``N`` estimates per method, methods numbered ``i`` in the order of
``meta["methods"]``):

========================  ==============  ===============================================
member                    dtype, shape    content
========================  ==============  ===============================================
``meta``                  uint8 (bytes,)  JSON: ``format``, ``schema`` (:data:`SCHEMA_VERSION`),
                                          ``digest`` (of the sources), ``key`` (of the chunk),
                                          ``start``, ``simulate_s``, ``frames`` (N),
                                          ``methods``, ``seconds`` (per method),
                                          ``estimators`` and ``reasons`` (per method, one
                                          string or null per estimate)
``<i>_time_s``            float64 (N,)    :attr:`EgoMotion.time_s` [s]
``<i>_velocity_mps``      float64 (N, 3)  :attr:`EgoMotion.velocity_mps` [m/s]
``<i>_angular_velocity``  float64 (N, 3)  :attr:`EgoMotion.angular_velocity_radps` [rad/s]
``<i>_covariance``        float64 (N,6,6) :attr:`EgoMotion.covariance`
``<i>_n_detections``      int64 (N,)      :attr:`EgoMotion.n_detections`
``<i>_valid``             bool (N,)       :attr:`EgoMotion.valid`
========================  ==============  ===============================================

Only the ``"reason"`` of each estimate's diagnostics is kept (as a string); every other
diagnostic (inlier counts, residual scales) is dropped, so an estimate read from the cache
has ``diagnostics == {"reason": ...}`` or ``{}``. Nothing of the evaluation's rows depends on
them.

A damaged (truncated, not an archive, wrong shapes or types) or foreign (another schema
version, source digest or chunk key) entry is a miss: :class:`ChunkCache` logs a warning
through :func:`logging.getLogger` (``radar_odom.cache``) and the chunk is computed again and
its entry rewritten.
"""

from __future__ import annotations

import io
import json
import logging
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from radar_odom.atomic import write_bytes_atomic
from radar_odom.egomotion.base import EgoMotion
from radar_odom.errors import ConfigError, DataFormatError, OutputError

if TYPE_CHECKING:  # pragma: no cover
    from radar_odom.evaluate import ChunkResult

__all__ = ["SCHEMA_VERSION", "FORMAT", "CacheStats", "ChunkCache", "encode_chunk", "decode_chunk"]

_log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
"""Version of the entry layout; an entry of another version is a miss."""
FORMAT = "radar_odom chunk cache"
"""``meta["format"]`` of every entry."""
_PREFIX = "chunk-"
_SUFFIX = ".npz"
_ARRAYS = ("time_s", "velocity_mps", "angular_velocity", "covariance", "n_detections", "valid")
"""Per-method members of an entry (prefixed ``<i>_``)."""
_SHAPES = {
    "time_s": (),
    "velocity_mps": (3,),
    "angular_velocity": (3,),
    "covariance": (6, 6),
    "n_detections": (),
    "valid": (),
}
"""Trailing shape of each member (the leading axis is the estimate)."""
_KINDS = {
    "time_s": "f",
    "velocity_mps": "f",
    "angular_velocity": "f",
    "covariance": "f",
    "n_detections": "iu",
    "valid": "b",
}
"""Allowed dtype kinds of each member."""
_BYTES_PER_ESTIMATE = 8 * (1 + 3 + 3 + 36 + 1) + 1
"""Array bytes of one estimate (bounds what a valid entry can hold)."""
_META_LIMIT = 1 << 20
"""Bytes of JSON allowed per entry beyond the reasons' text."""


@dataclass(frozen=True)
class CacheStats:
    """What one :class:`ChunkCache` did."""

    reused: int
    """Entries read and used."""
    missing: int
    """Chunks without an entry."""
    rejected: int
    """Entries that were damaged or foreign (each logged as a warning) and recomputed."""
    stored: int
    """Entries written."""

    @property
    def total(self) -> int:
        """Chunks looked up."""
        return self.reused + self.missing + self.rejected


def encode_chunk(result: "ChunkResult", digest: str, key: str) -> bytes:
    """The bytes of a cache entry of one chunk result (see the module notes for the layout).

    Parameters
    ----------
    result : ChunkResult
        Estimates of one chunk, per method.
    digest : str
        Digest of the sources the estimates depend on.
    key : str
        The chunk's key (its definition and ``digest``).

    Returns
    -------
    bytes
        An ``.npz`` archive (no pickled objects).
    """
    methods = list(result.estimates)
    counts = {len(result.estimates[m]) for m in methods}
    if len(counts) > 1:
        raise ConfigError(f"encode_chunk: expected as many estimates for every method, got {sorted(counts)}")
    n = counts.pop() if counts else 0
    arrays: dict[str, np.ndarray] = {}
    estimators: dict[str, list[str]] = {}
    reasons: dict[str, list[str | None]] = {}
    for i, m in enumerate(methods):
        ests = result.estimates[m]
        arrays[f"{i}_time_s"] = np.array([e.time_s for e in ests], dtype=np.float64).reshape(n)
        arrays[f"{i}_velocity_mps"] = np.array([e.velocity_mps for e in ests], dtype=np.float64).reshape(n, 3)
        rates = [e.angular_velocity_radps for e in ests]
        arrays[f"{i}_angular_velocity"] = np.array(rates, dtype=np.float64).reshape(n, 3)
        arrays[f"{i}_covariance"] = np.array([e.covariance for e in ests], dtype=np.float64).reshape(n, 6, 6)
        arrays[f"{i}_n_detections"] = np.array([e.n_detections for e in ests], dtype=np.int64).reshape(n)
        arrays[f"{i}_valid"] = np.array([e.valid for e in ests], dtype=bool).reshape(n)
        estimators[m] = [str(e.method) for e in ests]
        reasons[m] = [str(e.diagnostics["reason"]) if "reason" in e.diagnostics else None for e in ests]
    meta = {
        "format": FORMAT,
        "schema": SCHEMA_VERSION,
        "digest": digest,
        "key": key,
        "start": int(result.start),
        "simulate_s": float(result.simulate_s),
        "frames": n,
        "methods": methods,
        "seconds": {m: float(result.seconds[m]) for m in methods},
        "estimators": estimators,
        "reasons": reasons,
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta, allow_nan=False).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def decode_chunk(
    data: bytes | os.PathLike[str] | str,
    digest: str,
    key: str,
    methods: tuple[str, ...] | None = None,
    frames: int | None = None,
) -> "ChunkResult":
    """The chunk result of a cache entry, checked against what it should hold.

    Parameters
    ----------
    data : bytes or path
        The entry's bytes, or its file.
    digest, key : str
        The source digest and chunk key the entry must have been written for.
    methods : tuple of str, optional
        The methods it must hold, in order.
    frames : int, optional
        The number of estimates per method it must hold.

    Returns
    -------
    ChunkResult
        With :class:`EgoMotion` objects rebuilt from the arrays (diagnostics: the reason only).

    Raises
    ------
    DataFormatError
        If the entry is damaged (not an archive, truncated, a member missing or of the wrong
        dtype or shape, an object array) or foreign (another format, schema version, digest,
        key, methods or number of frames); :class:`ChunkCache` turns it into a logged miss.
    """
    from radar_odom.evaluate import ChunkResult

    source = io.BytesIO(data) if isinstance(data, (bytes, bytearray)) else Path(data)
    limit = _META_LIMIT + (frames if frames is not None else 1 << 16) * (_BYTES_PER_ESTIMATE + 4096) * max(
        len(methods or ()), 1
    )
    try:
        with zipfile.ZipFile(source) as archive:  # sizes first: a bomb is a miss, not a MemoryError
            for info in archive.infolist():
                if info.file_size > limit:
                    raise DataFormatError(
                        f"member {info.filename} of {info.file_size} bytes, more than the {limit} a chunk can hold"
                    )
        if isinstance(source, io.BytesIO):
            source.seek(0)
        with np.load(source, allow_pickle=False) as npz:
            meta = json.loads(bytes(_member(npz, "meta", "u", None, None)).decode("utf-8"))
            if not isinstance(meta, dict):
                raise DataFormatError(f"meta is a JSON {type(meta).__name__}, expected an object")
            if meta.get("format") != FORMAT or meta.get("schema") != SCHEMA_VERSION:
                raise DataFormatError(
                    f"format {meta.get('format')!r} schema {meta.get('schema')!r}, "
                    f"expected {FORMAT!r} schema {SCHEMA_VERSION}"
                )
            if meta.get("digest") != digest:
                raise DataFormatError("written by other sources (digest differs)")
            if meta.get("key") != key:
                raise DataFormatError(f"key {str(meta.get('key'))[:40]!r}, expected {key!r}")
            names = meta["methods"]
            if not isinstance(names, list) or not all(isinstance(m, str) for m in names):
                raise DataFormatError("methods: expected a list of names")
            if methods is not None and tuple(names) != tuple(methods):
                raise DataFormatError(f"methods {names}, expected {list(methods)}")
            n = meta["frames"]
            if not isinstance(n, int) or isinstance(n, bool) or n < 0 or (frames is not None and n != frames):
                raise DataFormatError(f"frames {n!r}, expected {frames if frames is not None else 'a count'}")
            estimates: dict[str, list[EgoMotion]] = {}
            seconds: dict[str, float] = {}
            for i, m in enumerate(names):
                cols = {a: _member(npz, f"{i}_{a}", _KINDS[a], n, _SHAPES[a]) for a in _ARRAYS}
                estimators = _strings(meta["estimators"][m], n, f"estimators[{m!r}]", allow_none=False)
                reasons = _strings(meta["reasons"][m], n, f"reasons[{m!r}]", allow_none=True)
                estimates[m] = [
                    EgoMotion(
                        float(cols["time_s"][k]),
                        cols["velocity_mps"][k],
                        cols["angular_velocity"][k],
                        cols["covariance"][k],
                        int(cols["n_detections"][k]),
                        bool(cols["valid"][k]),
                        estimators[k],
                        {} if reasons[k] is None else {"reason": reasons[k]},
                    )
                    for k in range(n)
                ]
                seconds[m] = _number(meta["seconds"][m], f"seconds[{m!r}]")
            start = meta["start"]
            if not isinstance(start, int) or isinstance(start, bool):
                raise DataFormatError(f"start {start!r}, expected an integer")
            return ChunkResult(start, estimates, seconds, _number(meta["simulate_s"], "simulate_s"))
    except DataFormatError:
        raise
    except _UNREADABLE as exc:
        # ValueError covers bad JSON and UTF-8, an object array refused by allow_pickle=False,
        # a bad .npy header, and ConfigError from EgoMotion.
        text = " ".join(str(exc).split())[:200]
        raise DataFormatError(f"unreadable ({type(exc).__name__}: {text})") from None


_UNREADABLE = (
    OSError,
    EOFError,
    ValueError,
    KeyError,
    TypeError,
    IndexError,
    zipfile.BadZipFile,
    zlib.error,
    MemoryError,  # an .npy header claiming a huge shape
)
"""What reading a damaged entry can raise (besides DataFormatError)."""


def _member(npz: Any, name: str, kinds: str, n: int | None, shape: tuple[int, ...] | None) -> np.ndarray:
    """One array of an entry, with its dtype kind and shape checked."""
    if name not in npz.files:
        raise DataFormatError(f"member {name} missing")
    array = npz[name]
    if array.dtype.kind not in kinds:
        raise DataFormatError(f"member {name} has dtype {array.dtype}, expected kind {kinds!r}")
    if n is None:
        if array.ndim != 1:
            raise DataFormatError(f"member {name} has shape {array.shape}, expected a vector")
    elif array.shape != (n, *shape):
        raise DataFormatError(f"member {name} has shape {array.shape}, expected {(n, *shape)}")
    return array


def _strings(values: Any, n: int, name: str, allow_none: bool) -> list[Any]:
    if not isinstance(values, list) or len(values) != n:
        raise DataFormatError(f"{name}: expected a list of {n} entries")
    if not all(isinstance(v, str) or (allow_none and v is None) for v in values):
        raise DataFormatError(f"{name}: expected strings{' or null' if allow_none else ''}")
    return values


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataFormatError(f"{name}: expected a number, got {value!r}")
    return float(value)


class ChunkCache:
    """A folder of chunk entries: look up, store, count.

    Parameters
    ----------
    folder : path
        Created when missing (with its parents).
    digest : str
        Digest of the sources the estimates depend on; an entry of another digest is a miss.

    Raises
    ------
    ConfigError
        If ``folder`` names an existing file, not a folder.
    OutputError
        If the folder cannot be created.
    """

    def __init__(self, folder: str | os.PathLike[str], digest: str) -> None:
        self.folder = Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise ConfigError(f"cache folder {self.folder}: it is a file, expected a folder (or a new name)")
        if not self.folder.parent.is_dir():
            raise ConfigError(f"cache folder {self.folder}: its parent {self.folder.parent} does not exist")
        try:
            self.folder.mkdir(exist_ok=True)
        except OSError as exc:
            reason = exc.strerror or exc
            raise OutputError(f"cache folder {self.folder}: cannot create it ({reason})") from None
        self.digest = digest
        self._reused = self._missing = self._rejected = self._stored = 0

    def path(self, key: str) -> Path:
        """The entry file of a chunk key."""
        return self.folder / f"{_PREFIX}{key}{_SUFFIX}"

    def load(
        self, key: str, methods: tuple[str, ...] | None = None, frames: int | None = None
    ) -> "ChunkResult | None":
        """The cached result of a chunk, or None (missing; damaged or foreign: logged as a warning).

        Parameters
        ----------
        key : str
            The chunk's key.
        methods : tuple of str, optional
            The methods the entry must hold.
        frames : int, optional
            The estimates per method it must hold.

        Returns
        -------
        ChunkResult or None
        """
        path = self.path(key)
        if not path.is_file():
            self._missing += 1
            return None
        try:
            result = decode_chunk(path, self.digest, key, methods, frames)
        except DataFormatError as exc:
            _log.warning("cache entry %s is not usable (%s); recomputing the chunk", path, exc)
            self._rejected += 1
            return None
        self._reused += 1
        return result

    def store(self, key: str, result: "ChunkResult") -> Path:
        """Write a chunk's entry atomically (a failed write leaves no entry, or the old one).

        Parameters
        ----------
        key : str
            The chunk's key.
        result : ChunkResult

        Returns
        -------
        Path
            The entry file.

        Raises
        ------
        OutputError
            If the file cannot be written.
        """
        path = write_bytes_atomic(self.path(key), encode_chunk(result, self.digest, key))
        self._stored += 1
        return path

    @property
    def stats(self) -> CacheStats:
        """Counts so far."""
        return CacheStats(self._reused, self._missing, self._rejected, self._stored)
