"""Report the maintainability numbers the project holds itself to, and whether each is within its limit.

    python tools/check_quality.py                 # from the repository root: a table
    python tools/check_quality.py --json q.json   # the same, with every offending site, as JSON
    python tools/check_quality.py --strict        # exit status 1 when a number is over its limit
    python tools/check_quality.py --no-duplicates # skip the `duplicates` run (it takes a while)

Library code is every source file git tracks under wrinkle_jax/ and kernels/ (Python, C++, CUDA).

- big files: library files over 600 lines;
- long functions: Python functions (and methods) over 80 lines;
- environment sites: lines of library code that read the environment (`os.environ`, `getenv`);
- lab-note lines: comment or docstring lines of library code holding a timing (a number followed by
  ns/us/ms/s/min, or a speed-up such as 2.7x), a date (20YY-MM), a card or CPU model (H100, H200, A100,
  V100, RTX, EPYC, Xeon) or a `benchmarks/results` path;
- outside references: comment or docstring lines that point at files outside the repository
  (DESIGN.md, paper.md) or at issue numbers;
- README size in bytes; files under benchmarks/results/;
- duplicate pairs: the pair count `duplicates --most 200` prints over the whole tree, and how many of
  those pairs have a side in library code.
"""
from __future__ import annotations

import argparse
import ast
import io
import json
import re
import shutil
import subprocess
import sys
import tokenize
from pathlib import Path

LIBRARY = ("wrinkle_jax", "kernels")
SOURCE = (".py", ".cpp", ".cc", ".c", ".h", ".hpp", ".cu", ".cuh")
LIMITS = {"big_files": 0, "long_functions": 0, "environment_sites": 1, "lab_note_lines": 5,
          "outside_references": 0, "readme_bytes": 8192, "results_files": 40, "duplicate_pairs": 12}

LAB_NOTE = re.compile(
    r"\b\d+(?:\.\d+)?\s?(?:ns|us|µs|ms|s|min)\b"  # a timing
    r"|\b\d+(?:\.\d+)?x\b"  # a speed-up factor
    r"|\b20\d\d-\d\d"  # a date
    r"|\b(?:H100|H200|A100|V100|RTX\s?\d+|EPYC|Xeon)\b"  # a card or a CPU model
    r"|benchmarks/results")
OUTSIDE = re.compile(r"DESIGN\.md|paper\.md|\bissues? #?\d+|(?<![\w&])#\d+\b", re.IGNORECASE)
ENVIRON = re.compile(r"os\.environ|getenv\(|environ\[")


def library_files(root: Path) -> list[Path]:
    """The source files git tracks under the library folders (every file below them without git)."""
    try:
        out = subprocess.run(["git", "-C", str(root), "ls-files", *LIBRARY], capture_output=True, text=True,
                             check=True).stdout.split()
        files = [root / f for f in out]
    except (OSError, subprocess.CalledProcessError):
        files = [p for d in LIBRARY for p in (root / d).rglob("*") if p.is_file()]
    return sorted(p for p in files if p.suffix in SOURCE and p.exists())


def prose_lines(path: Path, text: str) -> list[tuple[int, str]]:
    """(line number, text) of every comment and docstring line of one source file."""
    if path.suffix != ".py":
        return [(i, line) for i, line in enumerate(text.splitlines(), 1)
                if re.search(r"//|/\*|^\s*\*", line)]
    lines = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT:
            lines.append((tok.start[0], tok.string))
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                    and isinstance(first.value.value, str)):
                src = text.splitlines()[first.lineno - 1:first.end_lineno]
                lines.extend((first.lineno + k, line) for k, line in enumerate(src))
    return sorted(set(lines))


def long_functions(path: Path, text: str, limit: int = 80) -> list[str]:
    tree = ast.parse(text)
    return [f"{path}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)" for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > limit]


def duplicate_pairs(root: Path, seconds: int) -> dict:
    """The pair count of `duplicates --most 200`, and the pairs with a side in library code."""
    if shutil.which("duplicates") is None:
        return {"pairs": None, "library_pairs": None, "note": "`duplicates` is not on PATH"}
    out = subprocess.run(["duplicates", "--most", "200", "--seconds", str(seconds), "--repo", str(root)],
                         capture_output=True, text=True).stdout
    first = out.splitlines()[0] if out else ""
    m = re.match(r"(\d+) pairs?", first)
    rows = [line for line in out.splitlines() if re.match(r"D\d+ ", line)]
    in_lib = [r for r in rows
              if any(path.split("/")[0] in LIBRARY for path in re.findall(r"(\S+?):\d+-\d+", r))]
    return {"pairs": int(m.group(1)) if m else (0 if "no duplicates" in first else None),
            "library_pairs": len(in_lib), "summary": first, "rows": rows,
            "incomplete": [line for line in out.splitlines() if line.startswith("incomplete")]}


def measure(root: Path, duplicates: bool = True, seconds: int = 120) -> dict:
    big, longf, env, lab, outside = [], [], [], [], []
    for path in library_files(root):
        text = path.read_text(errors="replace")
        rel = path.relative_to(root)
        n = text.count("\n")
        if n > 600:
            big.append(f"{rel} ({n} lines)")
        if path.suffix == ".py":
            longf += long_functions(rel, text)
            env += [f"{rel}:{i}" for i, line in enumerate(text.splitlines(), 1)
                    if ENVIRON.search(line) and not line.lstrip().startswith("#")]
        for i, line in prose_lines(path, text):
            if LAB_NOTE.search(line):
                lab.append(f"{rel}:{i}: {line.strip()}")
            if OUTSIDE.search(line):
                outside.append(f"{rel}:{i}: {line.strip()}")
    results = root / "benchmarks" / "results"
    readme = root / "README.md"
    report = {
        "big_files": big, "long_functions": longf, "environment_sites": env, "lab_note_lines": lab,
        "outside_references": outside,
        "readme_bytes": readme.stat().st_size if readme.exists() else None,
        "results_files": sum(1 for p in results.rglob("*") if p.is_file()) if results.exists() else 0,
    }
    if duplicates:
        report["duplicates"] = duplicate_pairs(root, seconds)
    return report


def verdicts(report: dict) -> list[tuple[str, int | None, int, bool]]:
    rows = []
    for key, limit in LIMITS.items():
        if key == "duplicate_pairs":
            if "duplicates" not in report:
                continue
            value = report["duplicates"]["pairs"]
        else:
            value = report[key] if isinstance(report[key], (int, type(None))) else len(report[key])
        rows.append((key, value, limit, value is not None and value <= limit))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=".", help="repository root (default: the current directory)")
    ap.add_argument("--json", default=None, help="write the whole report, every site included, here")
    ap.add_argument("--no-duplicates", action="store_true", help="skip the `duplicates` run")
    ap.add_argument("--seconds", type=int, default=120, help="time given to `duplicates`")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a number is over its limit")
    ap.add_argument("--quiet", action="store_true", help="only the table, not the offending sites")
    args = ap.parse_args(argv)
    root = Path(args.root).resolve()
    report = measure(root, duplicates=not args.no_duplicates, seconds=args.seconds)
    rows = verdicts(report)
    for key, value, limit, ok in rows:
        extra = ""
        if key == "duplicate_pairs":
            extra = f"  ({report['duplicates']['library_pairs']} with a side in library code)"
        print(f"{key:20s} {value!s:>7} (limit {limit:>5})  {'ok' if ok else 'OVER'}{extra}")
    if not args.quiet:
        for key in ("big_files", "long_functions", "environment_sites", "lab_note_lines", "outside_references"):
            for site in report[key]:
                print(f"  {key}: {site}")
    if args.json:
        report["verdicts"] = [dict(measure=k, value=v, limit=lim, ok=ok) for k, v, lim, ok in rows]
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 1 if args.strict and not all(ok for *_, ok in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
