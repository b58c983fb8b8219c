"""The sweep's table: setting ids, the CSV columns, writing, resuming, reading and merging rows.

Values are written as text that `read_results` types back: booleans as true / false, floats by `repr`,
lists and dicts as JSON, None as an empty cell. A row's key is (setting_id, scene_id); a table opened
to resume reports the keys it already holds, after dropping a last line torn by an interruption.
"""
from __future__ import annotations

import csv
import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

OWN_KEYS = ("label", "mask")
MASK_SOURCES = ("rgb", "true", "depth")
RESULT_COLUMNS = ("scene_id", "scene_index", "row", "col", "x", "y", "z", "score", "success", "distance_px",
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


def read_results(path) -> list[dict]:
    """Rows of a sweep CSV as dicts with typed values (bool, int, float, lists; None where empty)."""
    path = Path(path)
    with open(path, newline="") as f:
        return [{k: _decode(v) for k, v in row.items()} for row in csv.DictReader(f)]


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


def _open_table(path: Path, columns, resume):
    """Open path for appending rows; returns (file, writer, done keys). Drops a torn last line."""
    done = set()
    if path.exists() and resume:
        raw = path.read_bytes()
        if raw and not raw.endswith(b"\n"):
            raw = raw[: raw.rfind(b"\n") + 1]  # the interrupted row: recompute it
            path.write_bytes(raw)
        if raw:
            with open(path, newline="") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                if header != list(columns):
                    raise ValueError(
                        f"{path} holds a sweep with other columns ({header}); expected {list(columns)}. "
                        f"Use another out= path, or resume=False to overwrite it."
                    )
                for row in reader:
                    if len(row) == len(columns):
                        done.add((row[0], row[columns.index("scene_id")]))
    else:
        raw = b""
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "a" if raw else "w", newline="")
    w = csv.writer(f)
    if not raw:
        w.writerow(columns)
        f.flush()
    return f, w, done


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
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1, default=str))


def merge_results(parts, out) -> Path:
    """Merge part tables (same columns) into one CSV, in (scene_index, setting_index) order, as a
    single-process run writes it."""
    rows, header = [], None
    for p in parts:
        with open(p, newline="") as f:
            r = csv.reader(f)
            h = next(r)
            if header is None:
                header = h
            elif h != header:
                raise ValueError(f"{p} has other columns than {parts[0]}; these parts are not one sweep.")
            rows.extend(x for x in r if len(x) == len(h))
    si, gi = header.index("scene_index"), header.index("setting_index")
    rows.sort(key=lambda x: (int(x[si]), int(x[gi])))
    out = Path(out)
    tmp = out.with_suffix(out.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    tmp.replace(out)
    return out


def comparable(rows, *, drop=("time_s", "cpu_s", "version")) -> list[tuple]:
    """Rows as sorted tuples without the timing columns: for checking that two runs agree exactly."""
    out = []
    for r in rows:
        out.append(tuple(sorted((k, _encode(v)) for k, v in r.items() if k not in drop)))
    return sorted(out)

