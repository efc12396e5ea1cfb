"""Atomic file writes: a file is replaced whole or not at all.

Every file the library writes goes first to a temporary name in the target's own folder
(same file system, so the rename is atomic) and is renamed into place with
:func:`os.replace` only once it is complete; on any failure the temporary is removed and
the file it would have replaced is left as it was. A full disk, a file-size limit
(``ulimit -f``) or an interrupt therefore never leaves a truncated file under the target
name.

Use :func:`atomic_path` for writers that want a path (h5py, matplotlib, numpy), and
:func:`write_text_atomic` / :func:`write_json_atomic` / :func:`write_bytes_atomic` for
whole contents held in memory::

    from radar_odom.atomic import atomic_path, write_json_atomic

    with atomic_path(out / "figure.png") as tmp:
        fig.savefig(tmp, format="png")   # give the format: the temporary's suffix is not .png
    write_json_atomic(out / "results.json", payload)

Errors are :class:`~radar_odom.errors.OutputError` (a
:class:`~radar_odom.errors.RadarOdomError` and an :class:`OSError`), naming the target file
and the system's reason, so the command line reports them in one line.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from radar_odom.errors import OutputError

__all__ = ["atomic_path", "write_bytes_atomic", "write_text_atomic", "write_json_atomic"]

_TMP_PREFIX = "."
"""Temporaries are hidden files ``.<name>.<random>.tmp`` next to the target."""
_TMP_SUFFIX = ".tmp"


def _describe(exc: BaseException) -> str:
    """The system's reason for a failed write (e.g. "File too large"), on one line.

    Follows the exception's context to the first :class:`OSError` with an errno (libraries
    such as h5py raise a RuntimeError on close after the failed write itself).
    """
    seen = exc
    while seen is not None:
        if isinstance(seen, OSError) and seen.errno:
            return f"{os.strerror(seen.errno)}, errno {seen.errno}"
        seen = seen.__cause__ or seen.__context__
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path to write ``path`` through; renamed onto ``path`` when the block succeeds.

    Parameters
    ----------
    path : str or path-like
        The file to create or replace. Its folder must exist.

    Yields
    ------
    Path
        An empty, closed temporary file in the same folder as ``path``; the block writes it
        (it may also delete and recreate it, as h5py's ``"w"`` mode does).

    Raises
    ------
    OutputError
        If the folder does not exist, the temporary cannot be created, the block raises an
        :class:`OSError` (disk full, file-size limit, permissions), or the rename fails. The
        message names ``path``. Any other exception of the block propagates unchanged. In
        every failure the temporary is removed and an existing ``path`` is left untouched.

    Notes
    -----
    The file gets the permissions a plain ``open(path, "w")`` would give (``0o666`` less the
    umask), not the ``0o600`` of :func:`tempfile.mkstemp`; an existing file's mode is kept.
    """
    target = Path(path)
    folder = target.parent
    if not folder.is_dir():
        raise OutputError(f"{target}: cannot write, folder {folder} does not exist")
    if target.is_dir():
        raise OutputError(f"{target}: cannot write, it is a folder (expected a file name)")
    try:
        fd, name = tempfile.mkstemp(prefix=f"{_TMP_PREFIX}{target.name}.", suffix=_TMP_SUFFIX, dir=folder)
    except OSError as exc:
        raise OutputError(f"{target}: cannot write ({_describe(exc)})") from None
    tmp = Path(name)
    try:
        os.close(fd)
        try:
            os.chmod(tmp, target.stat().st_mode & 0o7777 if target.exists() else 0o666 & ~_umask())
        except OSError:
            pass  # permissions are a nicety; the content is what matters
        try:
            yield tmp
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"{target}: cannot write ({_describe(exc)}); the previous file, if any, is kept") from None
        try:
            os.replace(tmp, target)
        except OSError as exc:
            raise OutputError(f"{target}: cannot move the new file into place ({_describe(exc)})") from None
    finally:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        except OSError:  # pragma: no cover - best effort clean-up
            pass


def _umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`).

    Parameters
    ----------
    path : str or path-like
        File to create or replace; its folder must exist.
    data : bytes
        The whole content.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        If the file cannot be written; an existing file is left as it was.
    """
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`).

    Parameters
    ----------
    path : str or path-like
        File to create or replace; its folder must exist.
    text : str
        The whole content.
    encoding : str
        Text encoding (default UTF-8).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        If the file cannot be written; an existing file is left as it was.
    """
    return write_bytes_atomic(path, text.encode(encoding))


def write_json_atomic(path: str | os.PathLike[str], payload: Any, *, indent: int | None = 2, **dumps: Any) -> Path:
    """Serialise ``payload`` as JSON and write it to ``path`` atomically.

    The payload is serialised completely before anything is written, so a value JSON cannot
    hold leaves no file behind.

    Parameters
    ----------
    path : str or path-like
        File to create or replace; its folder must exist.
    payload : any
        JSON-serialisable object.
    indent : int or None
        Passed to :func:`json.dumps` (default 2).
    **dumps
        Further :func:`json.dumps` options (e.g. ``allow_nan=False``, ``sort_keys=True``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        If the file cannot be written; an existing file is left as it was.
    TypeError, ValueError
        From :func:`json.dumps`, if ``payload`` is not serialisable (nothing is written).
    """
    text = json.dumps(payload, indent=indent, **dumps)
    return write_text_atomic(path, text + "\n")
