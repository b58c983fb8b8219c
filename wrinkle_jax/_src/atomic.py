"""Writes that survive faults, and output folders checked before any work.

Every file the package writes goes through `atomic_open` (or a helper built on it): the bytes go to a
temporary file in the target's folder, are flushed and fsynced, and the temporary file is renamed over
the target (`os.replace`, atomic on POSIX and Windows within one file system). A crash, a kill or a full
disk therefore leaves the old file or the new one, never a truncated one; a failed write removes its
temporary file and raises `OutputError`, one line saying what could not be written and why.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile


class OutputError(OSError):
    """A file or folder the package was asked to write cannot be written (the message says why)."""


def _why(e: OSError) -> str:
    return e.strerror or str(e) or type(e).__name__


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", **kwargs):
    """Open `path` for writing through a temporary file that replaces it only once fully written.

    mode is "w" (text, utf-8 unless `encoding` is given) or "wb". Permissions follow the old file if
    there is one, else the umask.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode must be 'w' or 'wb', got {mode!r}.")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if mode == "w":
        kwargs.setdefault("encoding", "utf-8")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise OutputError(f"cannot write {path!r}: {_why(e)}") from None
    try:
        try:
            mode_bits = os.stat(path).st_mode & 0o777
        except OSError:
            umask = os.umask(0)
            os.umask(umask)
            mode_bits = 0o666 & ~umask
        os.chmod(tmp, mode_bits)
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        _discard(tmp)
        raise OutputError(f"cannot write {path!r}: {_why(e)}") from None
    except BaseException:
        _discard(tmp)
        raise


def _discard(tmp):
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def write_text(path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def write_bytes(path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def write_json(path, obj, **kwargs) -> None:
    kwargs.setdefault("indent", 2)
    write_text(path, json.dumps(obj, **kwargs) + "\n")


def save_npz(path, compressed: bool = True, **arrays) -> None:
    """np.savez(_compressed) to exactly `path` (NumPy would append ".npz" to a bare name)."""
    import numpy as np

    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    write_bytes(path, buf.getvalue())


def npz_name(path):
    """The file np.savez would write for `path`: ".npz" appended to a str or Path without it."""
    if isinstance(path, (str, os.PathLike)):
        p = os.fspath(path)
        return p if p.endswith(".npz") else p + ".npz"
    return path


def save_figure(fig, path, **kwargs) -> None:
    """fig.savefig to `path`, the format taken from its suffix."""
    fmt = os.path.splitext(os.fspath(path))[1].lstrip(".").lower() or "png"
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, **kwargs)
    write_bytes(path, buf.getvalue())


def check_output_dir(path, what: str = "--out") -> str:
    """Make sure `path` is (or can become) a writable folder, before any computation.

    Returns the absolute path (created if missing). Raises OutputError naming the problem: the path
    is an existing file, a parent is a file, or the folder cannot be written.
    """
    path = os.fspath(path)
    full = os.path.abspath(path)
    if os.path.exists(full) and not os.path.isdir(full):
        raise OutputError(f"{what} {path!r} is an existing file; give a folder (it is created if missing).")
    parent = full
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputError(f"{what} {path!r} lies under {parent!r}, which is a file, not a folder.")
    try:
        os.makedirs(full, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{what} {path!r} cannot be created: {_why(e)}") from None
    if not os.access(full, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {path!r} is not writable (permission denied); choose another folder.")
    return full
