"""The sweep's table: setting ids, the CSV columns, writing, resuming, reading and merging rows.

Values are written as text that `read_results` types back: booleans as true / false, floats by `repr`,
lists and dicts as JSON, None as an empty cell. A row's key is (setting_id, scene_id, shape, scene_hash,
schema): the setting (backend included), the scene by name and by content, the frame shape and the
version of the settings' meaning (SCHEMA_VERSION); a resumed sweep reuses only rows of its own keys. A
table is written by one process at a time (a lock file beside it, `fcntl.flock`, released when the
process ends however it ends); each row goes out as one write and flush, and a last line torn by an
interruption is dropped with a warning.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from .atomic import OutputError, write_json, write_text

OWN_KEYS = ("label", "mask")
MASK_SOURCES = ("rgb", "true", "depth")
# Bumped whenever a setting's keys change meaning, so rows of an older meaning are recomputed.
SCHEMA_VERSION = 2
KEY_COLUMNS = ("setting_id", "scene_id", "shape", "scene_hash", "schema")
# Read back as text, never as numbers (a hex digest such as "12e4..." would otherwise become a float).
TEXT_COLUMNS = ("setting_id", "scene_id", "shape", "scene_hash")
RESULT_COLUMNS = ("scene_id", "scene_index", "shape", "scene_hash", "schema", "row", "col", "x", "y", "z", "score", "success", "distance_px",
                  "distance_m", "time_s", "cpu_s", "error", "version")


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in sorted(v.items())}
    return v


def setting_id(setting: dict) -> str:
    """A stable 10-hex-digit id of a setting (its options as canonical JSON; the label does not count)."""
    opts = {k: v for k, v in setting.items() if k != "label"}
    blob = json.dumps(_jsonable(opts), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


def setting_label(setting: dict) -> str:
    if "label" in setting:
        return str(setting["label"])
    return " ".join(f"{k}={v}" for k, v in setting.items())


def _check_settings(settings) -> list[dict]:
    from .grasp import STRATEGIES

    settings = list(settings)
    if not settings:
        raise ValueError("settings is empty: give at least one dict of select_grasp options (see grid()).")
    for s in settings:
        if not isinstance(s, dict):
            raise TypeError(f"each setting must be a dict of select_grasp options, got {type(s).__name__}.")
        if s.get("mask", "rgb") not in MASK_SOURCES:
            raise ValueError(f"setting 'mask' must be one of {MASK_SOURCES}, got {s['mask']!r} in {s}.")
        if "strategy" in s and s["strategy"] not in STRATEGIES:
            raise ValueError(f"setting strategy must be one of {STRATEGIES}, got {s['strategy']!r} in {s}.")
        for k in ("depth", "rgb", "intrinsics"):
            if k in s:
                raise ValueError(f"setting key {k!r} is the scene's; remove it from {s}.")
    ids = [setting_id(s) for s in settings]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"the grid holds the same setting twice (ids {dup}); remove the duplicates.")
    return settings


def _encode(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (int, np.integer, str)):
        return str(v)
    return json.dumps(_jsonable(v), sort_keys=True)


def _decode(s: str):
    if s == "":
        return None
    if s in ("true", "false"):
        return s == "true"
    for cast in (int, float):
        try:
            return cast(s)
        except ValueError:
            pass
    if s[0] in "[{":
        try:
            return json.loads(s)
        except ValueError:
            pass
    return s


def _complete_lines(path: Path) -> tuple[bytes, int]:
    """The file's bytes up to its last newline, and how many bytes of a torn last line follow."""
    raw = path.read_bytes()
    keep = raw.rfind(b"\n") + 1 if raw and not raw.endswith(b"\n") else len(raw)
    return raw[:keep], len(raw) - keep


def _parse(raw: bytes, path) -> tuple[list | None, list[list]]:
    reader = csv.reader(io.StringIO(raw.decode("utf-8"), newline=""))
    header = next(reader, None)
    rows = [r for r in reader if header is not None and len(r) == len(header)]
    return header, rows


def read_results(path) -> list[dict]:
    """Rows of a sweep CSV as dicts with typed values (bool, int, float, lists; None where empty).

    A last line without its newline (a row torn by a kill) is left out with a warning.
    """
    path = Path(path)
    raw, torn = _complete_lines(path)
    if torn:
        warnings.warn(f"{path}: incomplete last line ({torn} bytes, a row torn by an interruption) "
                      "left out.", RuntimeWarning, stacklevel=2)
    header, rows = _parse(raw, path)
    if header is None:
        return []
    return [{k: (v if k in TEXT_COLUMNS else _decode(v)) for k, v in zip(header, r)} for r in rows]


def row_key(row: dict) -> tuple:
    """The key of a typed row (as read_results gives it): which rows a resumed sweep reuses."""
    return tuple(_encode(row.get(c)) for c in KEY_COLUMNS)


def _columns(settings) -> list[str]:
    keys = []
    for s in settings:
        for k in s:
            if k != "label" and k not in keys:
                keys.append(k)
    clash = set(keys) & set(RESULT_COLUMNS + ("setting_id", "setting_index", "label"))
    if clash:
        raise ValueError(f"setting keys {sorted(clash)} clash with result columns; rename them.")
    return ["setting_id", "setting_index", "label"] + keys + list(RESULT_COLUMNS)


class SweepLocked(OutputError):
    """Another process is writing the same sweep table."""


class Table:
    """A sweep CSV open for appending rows, locked against other processes for as long as it is open.

    The header is written with the first row, so a sweep that fails before its first row leaves no
    file behind (an existing table is kept as it was).
    """

    def __init__(self, path: Path, columns, resume: bool):
        self.path, self.columns, self.done, self._f = Path(path), list(columns), set(), None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = _acquire(self.path)
        try:
            self._fresh = not (self.path.exists() and resume)
            if not self._fresh:
                self._load()
        except BaseException:
            self.close()
            raise

    def _load(self):
        raw, torn = _complete_lines(self.path)
        if torn:
            warnings.warn(f"{self.path}: incomplete last line dropped ({torn} bytes, a row torn by an "
                          "interruption); its row is computed again.", RuntimeWarning, stacklevel=4)
            os.truncate(self.path, len(raw))
        header, rows = _parse(raw, self.path)
        if header is None:
            self._fresh = True
            return
        if header != self.columns:
            raise ValueError(
                f"{self.path} holds a sweep with other columns ({header}); expected {self.columns}. "
                f"Use another out= path, or resume=False to overwrite it.")
        idx = [self.columns.index(c) for c in KEY_COLUMNS]
        self.done = {tuple(r[i] for i in idx) for r in rows}

    def append(self, cells):
        if self._f is None:
            if self._fresh:
                write_text(self.path, _csv_line(self.columns))
            self._f = open(self.path, "ab", buffering=0)
        end = os.fstat(self._f.fileno()).st_size
        try:
            data = _csv_line(cells).encode("utf-8")
            while data:  # one write per row (a kill tears at most the last line); short writes go on
                data = data[self._f.write(data):]
        except OSError as e:
            with contextlib.suppress(OSError):
                os.truncate(self.path, end)  # a full disk leaves no half row behind
            raise OutputError(f"cannot write {str(self.path)!r}: {e.strerror or e}") from None

    def close(self):
        if self._f is not None:
            with contextlib.suppress(OSError):
                self._f.close()
            self._f = None
        if self._lock is not None:
            _release(self._lock)
            self._lock = None


def _csv_line(cells) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def lock_path(path: Path) -> Path:
    return path.with_name(path.name + ".lock")


def _acquire(path: Path):
    """Hold `<path>.lock` (flock, exclusive, not waiting); returns (fd, lock path)."""
    import fcntl

    lp = lock_path(path)
    for _ in range(10):
        try:
            fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as e:
            raise OutputError(f"cannot write {str(path)!r}: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise SweepLocked(f"{path} is being written by another sweep (process {other}); wait for it to "
                              "finish or give another --out / out= path.") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lp).st_ino
        except FileNotFoundError:
            same = False
        if same:  # else the holder removed this lock file as we opened it: take the new one
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd, lp
        os.close(fd)
    raise SweepLocked(f"{path}: could not take its lock file {lp}; another sweep keeps replacing it.")


def _release(lock):
    fd, lp = lock
    with contextlib.suppress(OSError):
        os.unlink(lp)  # while still held, so no other process holds a lock on a removed file
    os.close(fd)  # closing the descriptor releases the flock (the kernel does it on any exit too)


def machine_info() -> dict:
    import jax

    info = {"python": platform.python_version(), "platform": platform.platform(), "machine": platform.machine(),
            "cpu_count": os.cpu_count(), "numpy": np.__version__, "jax": jax.__version__}
    try:
        info["devices"] = [str(d) for d in jax.local_devices()]
    except RuntimeError:  # pragma: no cover - no backend
        pass
    return info


def _write_meta(path: Path, settings, extra):
    from wrinkle_jax import __version__

    meta = {"version": __version__, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": machine_info(), "settings": [dict(setting_id=setting_id(s), **_jsonable(s)) for s in settings]}
    meta.update(extra)
    write_json(path.with_suffix(".json"), meta, indent=1, default=str)


def merge_results(parts, out) -> Path:
    """Merge part tables (same columns) into one CSV, in (scene_index, setting_index) order, as a
    single-process run writes it."""
    rows, header = [], None
    for p in parts:
        raw, _ = _complete_lines(Path(p))
        h, r = _parse(raw, p)
        if header is None:
            header = h
        elif h != header:
            raise ValueError(f"{p} has other columns than {parts[0]}; these parts are not one sweep.")
        rows.extend(r)
    si, gi = header.index("scene_index"), header.index("setting_index")
    rows.sort(key=lambda x: (int(x[si]), int(x[gi])))
    out = Path(out)
    write_text(out, "".join(_csv_line(x) for x in [header] + rows))
    return out


def comparable(rows, *, drop=("time_s", "cpu_s", "version")) -> list[tuple]:
    """Rows as sorted tuples without the timing columns: for checking that two runs agree exactly."""
    out = []
    for r in rows:
        out.append(tuple(sorted((k, _encode(v)) for k, v in r.items() if k not in drop)))
    return sorted(out)

