"""The commit a benchmark's numbers belong to, for every script's JSON, and where results go.

Where the checkout's git history is not the code being run (a copied working tree), the caller names the
commit in WRINKLE_JAX_COMMIT; what git said is kept beside it as `git_said`.
"""
from __future__ import annotations

import os
import subprocess

HERE = os.path.dirname(os.path.abspath(__file__))
# Every script's default output folder, under the current directory (git ignores it); the curated
# results in benchmarks/results/ are copied there by hand (results/README.md).
RESULTS = "wrinkle-jax-results"


def _git(*args):
    try:
        res = subprocess.run(["git", "-C", HERE, *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def provenance(short=False):
    """{"commit": hash or None, "dirty": bool or None[, "git_said": {...}]}: `dirty` is whether tracked
    files differ from the commit (None where unknown, as under WRINKLE_JAX_COMMIT)."""
    commit = _git("rev-parse", "--short" if short else "--verify", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no")
    info = {"commit": commit or None, "dirty": None if status is None else bool(status)}
    if os.environ.get("WRINKLE_JAX_COMMIT"):
        info = {"commit": os.environ["WRINKLE_JAX_COMMIT"], "dirty": None, "git_said": info}
    return info


def commit_label(short=True):
    """One string for a table or a log line: the commit, '+ working tree' when tracked files differ."""
    info = provenance(short)
    label = info["commit"] or "unknown"
    return label + (" + working tree" if info["dirty"] else "")
