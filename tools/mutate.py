"""Mutation testing: plant one small bug at a time in a library file and see whether its tests notice.

    python tools/mutate.py grasp                      # every mutant of one target (names: --list)
    python tools/mutate.py grasp --sample 40 --seed 0 # a fixed random sample of its mutants
    python tools/mutate.py grasp --only peaks         # only mutants inside the function `peaks`
    python tools/mutate.py --file wrinkle_jax/_src/grasp.py --tests "tests/test_grasp.py -k peaks"
    python tools/mutate.py grasp --dry-run            # list the mutants, run nothing

Each mutant is one AST edit, written over the file in the working tree (the original bytes are kept in
memory and written back in a `finally`, also on Ctrl-C): + <-> -, * <-> /, & <-> |, < <-> <=, > <-> >=,
== <-> !=, is <-> is not, in <-> not in, and <-> or, min <-> max, a numeric constant +1 / -1,
True <-> False, dropping one operand of `&` / `and` / `or` (a term of a boolean mask), dropping a
`+ 1` / `- 1` (slice ends, bounds), dropping `not` or a unary minus, `return X` -> `return None`.
Nothing in a `raise`, an f-string, an annotation or a line marked `# pragma: no mutate` is mutated.

For each mutant one pytest process runs the target's fast test selection with `-x -p no:cacheprovider`
under a timeout (3 x the unmutated run, at least 30 s more): a failing run kills the mutant, a passing
one lets it survive. The unmutated run must pass first. The target's compiled bytecode is deleted
before each run (a mutant of the same size written in the same second would otherwise reuse it).
Results go to OUT/<target>.json and a markdown table OUT/<target>.md (file:line, mutation, outcome).
The tool refuses a file with uncommitted changes, so `git checkout -- FILE` always restores it if the
process is killed hard.
"""
from __future__ import annotations

import argparse
import ast
import copy
import json
import random
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTEST = ["-x", "-q", "-p", "no:cacheprovider", "--no-header", "-o", "addopts="]

# target name -> (library file, fast test selection). Each selection runs in well under a minute on
# two cores and covers the file through the public or stage-level functions.
TARGETS = {
    "grasp": ("wrinkle_jax/_src/grasp.py", "tests/test_grasp.py"),
    "ref_entropy": ("wrinkle_jax/_src/reference/entropy.py", "tests/test_reference_entropy.py"),
    "ref_angles": ("wrinkle_jax/_src/reference/angles.py", "tests/test_reference_entropy.py"),
    "ref_normals": ("wrinkle_jax/_src/reference/normals.py", "tests/test_normals.py -k 'not warp'"),
    "ref_camera": ("wrinkle_jax/_src/reference/camera.py", "tests/test_points.py tests/test_normals.py -k 'not warp'"),
    "ref_concavity": ("wrinkle_jax/_src/reference/concavity.py", "tests/test_concavity.py -k 'not warp'"),
    "ref_continuity": ("wrinkle_jax/_src/reference/continuity.py", "tests/test_continuity.py -k 'not warp'"),
    "ref_descriptors": ("wrinkle_jax/_src/reference/descriptors.py", "tests/test_descriptors.py -k 'not warp'"),
    "ref_graspability": ("wrinkle_jax/_src/reference/graspability.py", "tests/test_graspability.py -k 'not warp'"),
    "ref_multiscale": ("wrinkle_jax/_src/reference/multiscale.py", "tests/test_multiscale.py -k 'not warp'"),
    "jax_entropy": ("wrinkle_jax/_src/jax_impl/entropy.py", "tests/test_entropy.py -k 'not warp'"),
    "jax_angles": ("wrinkle_jax/_src/jax_impl/angles.py", "tests/test_entropy.py -k 'not warp'"),
    "jax_normals": ("wrinkle_jax/_src/jax_impl/normals.py", "tests/test_normals.py -k 'not warp'"),
    "jax_camera": ("wrinkle_jax/_src/jax_impl/camera.py", "tests/test_normals.py -k 'not warp'"),
    "jax_concavity": ("wrinkle_jax/_src/jax_impl/concavity.py", "tests/test_concavity.py -k 'not warp'"),
    "jax_continuity": ("wrinkle_jax/_src/jax_impl/continuity.py", "tests/test_continuity.py -k 'not warp'"),
    "jax_descriptors": ("wrinkle_jax/_src/jax_impl/descriptors.py", "tests/test_descriptors.py -k 'not warp'"),
    "jax_graspability": ("wrinkle_jax/_src/jax_impl/graspability.py", "tests/test_graspability.py -k 'not warp'"),
    "jax_multiscale": ("wrinkle_jax/_src/jax_impl/multiscale.py", "tests/test_multiscale.py -k 'not warp'"),
    "warp_engine": ("kernels/entropy_engine.py", "tests/test_entropy.py tests/test_entropy_warp.py -k warp"),
    "warp_votes": ("kernels/entropy_votes.py", "tests/test_entropy.py tests/test_entropy_warp.py -k warp"),
    "warp_block": ("kernels/entropy_block.py", "tests/test_entropy.py tests/test_entropy_warp.py -k warp"),
    "warp_plan": ("kernels/entropy_plan.py", "tests/test_entropy.py tests/test_entropy_warp.py -k warp"),
    "warp_entropy": ("kernels/entropy.py", "tests/test_entropy.py tests/test_entropy_warp.py -k warp"),
    "wrinkledness_stage": ("wrinkle_jax/_src/ext_wrinkledness.py", "tests/test_wrinkledness.py tests/test_api.py"),
}

BINOP_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Div,
              ast.BitAnd: ast.BitOr, ast.BitOr: ast.BitAnd, ast.Pow: ast.Mult}
CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
            ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
NAME_SWAP = {"min": "max", "max": "min", "minimum": "maximum", "maximum": "minimum", "amin": "amax",
             "amax": "amin"}
SYMBOL = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.FloorDiv: "//", ast.BitAnd: "&",
          ast.BitOr: "|", ast.Pow: "**", ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==",
          ast.NotEq: "!=", ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in",
          ast.And: "and", ast.Or: "or"}


@dataclass
class Mutant:
    """One edit: replace the source span (line, col)-(end_line, end_col) (byte columns) with `text`."""

    line: int
    col: int
    end_line: int
    end_col: int
    text: str
    what: str
    function: str
    outcome: str = ""
    seconds: float = 0.0


def _skip_ranges(tree) -> list[tuple[int, int]]:
    """Line ranges never mutated: raise statements, f-strings, annotations."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Raise, ast.JoinedStr)):
            out.append((node.lineno, node.end_lineno))
        elif isinstance(node, ast.arg) and node.annotation is not None:
            out.append((node.annotation.lineno, node.annotation.end_lineno))
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.returns is not None:
            out.append((node.returns.lineno, node.returns.end_lineno))
        elif isinstance(node, ast.AnnAssign):
            out.append((node.annotation.lineno, node.annotation.end_lineno))
    return out


def _replaced(node, **changes) -> str:
    new = copy.copy(node)
    for k, val in changes.items():
        setattr(new, k, val)
    return "(" + ast.unparse(new) + ")"


def _binop_edits(node):
    op = type(node.op)
    if op in BINOP_SWAP:
        yield _replaced(node, op=BINOP_SWAP[op]()), f"{SYMBOL[op]} -> {SYMBOL[BINOP_SWAP[op]]}"
    if op in (ast.Add, ast.Sub) and isinstance(node.right, ast.Constant) and node.right.value == 1:
        yield "(" + ast.unparse(node.left) + ")", f"drop '{SYMBOL[op]} 1'"
    elif op is ast.BitAnd:
        yield "(" + ast.unparse(node.left) + ")", "drop the right term of '&'"
        yield "(" + ast.unparse(node.right) + ")", "drop the left term of '&'"


def _compare_edits(node):
    for i, op in enumerate(node.ops):
        if type(op) in CMP_SWAP:
            ops = list(node.ops)
            ops[i] = CMP_SWAP[type(op)]()
            yield _replaced(node, ops=ops), f"{SYMBOL[type(op)]} -> {SYMBOL[type(ops[i])]}"


def _boolop_edits(node):
    other = ast.Or if isinstance(node.op, ast.And) else ast.And
    yield _replaced(node, op=other()), f"{SYMBOL[type(node.op)]} -> {SYMBOL[other]}"
    for i in range(len(node.values)):
        rest = node.values[:i] + node.values[i + 1:]
        text = ast.unparse(rest[0]) if len(rest) == 1 else ast.unparse(ast.BoolOp(op=node.op, values=rest))
        yield "(" + text + ")", f"drop term {i + 1} of '{SYMBOL[type(node.op)]}'"


def _constant_edits(node):
    val = node.value
    if isinstance(val, bool):
        yield repr(not val), f"{val} -> {not val}"
    elif isinstance(val, (int, float)):
        for d in (1, -1):
            yield "(" + repr(val + d) + ")", f"{val!r} -> {val + d!r}"


def _edits(node):
    """(replacement text, description) pairs for one node, spanning the node itself."""
    if isinstance(node, ast.BinOp):
        yield from _binop_edits(node)
    elif isinstance(node, ast.Compare):
        yield from _compare_edits(node)
    elif isinstance(node, ast.BoolOp):
        yield from _boolop_edits(node)
    elif isinstance(node, ast.Constant):
        yield from _constant_edits(node)
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
        yield "(" + ast.unparse(node.operand) + ")", "drop 'not'" if isinstance(node.op, ast.Not) else "drop '-'"
    elif isinstance(node, ast.Name) and node.id in ("min", "max") and isinstance(node.ctx, ast.Load):
        yield NAME_SWAP[node.id], f"{node.id} -> {NAME_SWAP[node.id]}"
    elif isinstance(node, ast.Attribute) and node.attr in NAME_SWAP and isinstance(node.ctx, ast.Load):
        base = ast.unparse(node.value)
        yield f"{base}.{NAME_SWAP[node.attr]}", f"{node.attr} -> {NAME_SWAP[node.attr]}"


def _functions(tree) -> list[tuple[int, int, str]]:
    spans = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            spans.append((node.lineno, node.end_lineno, node.name))
    return spans


def _innermost(spans, line) -> str:
    inside = [s for s in spans if s[0] <= line <= s[1]]
    return min(inside, key=lambda s: s[1] - s[0])[2] if inside else "<module>"


def _is_string(node) -> bool:
    """Strings (docstrings, messages, keys) are never mutated."""
    return isinstance(node, ast.Constant) and isinstance(node.value, str)


def mutants_of(source: str) -> list[Mutant]:
    """Every mutant of a module's source, in source order."""
    tree = ast.parse(source)
    skip = _skip_ranges(tree)
    lines = source.splitlines()
    spans = _functions(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Return) and node.value is not None:
            targets = [(node.value, iter([("None", "return X -> return None")]))]
        elif isinstance(node, ast.expr) and not _is_string(node):
            targets = [(node, _edits(node))]
        else:
            continue
        for target, edits in targets:
            first, last = target.lineno, target.end_lineno
            if any(a <= first and last <= b for a, b in skip):
                continue
            if any("pragma: no mutate" in lines[i - 1] or "pragma: no cover" in lines[i - 1]
                   for i in range(first, last + 1)):
                continue
            for text, what in edits:
                out.append(Mutant(first, target.col_offset, last, target.end_col_offset, text, what,
                                  _innermost(spans, first)))
    return sorted(out, key=lambda m: (m.line, m.col, m.what))


def apply(source: bytes, m: Mutant) -> bytes:
    """The source with one mutant's span replaced (columns are byte offsets, as ast gives them)."""
    lines = source.splitlines(keepends=True)
    start = sum(len(x) for x in lines[: m.line - 1]) + m.col
    end = sum(len(x) for x in lines[: m.end_line - 1]) + m.end_col
    return source[:start] + m.text.encode() + source[end:]


def _drop_bytecode(path: Path) -> None:
    for pyc in (path.parent / "__pycache__").glob(path.stem + ".*.pyc"):
        pyc.unlink(missing_ok=True)


def run_tests(tests: str, timeout: float) -> tuple[str, float]:
    """'passed', 'failed' or 'timeout' for one pytest run of the selection, and its wall time."""
    cmd = ["nice", "-n", "10", sys.executable, "-m", "pytest", *PYTEST, *shlex.split(tests)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0
    if proc.returncode == 5:
        raise SystemExit(f"the selection {tests!r} collects no tests: fix the target's test selection")
    return ("passed" if proc.returncode == 0 else "failed"), time.perf_counter() - t0


def _terminate(signum, frame):
    raise SystemExit(f"stopped by signal {signum}")


def _check_clean(rel: str) -> None:
    res = subprocess.run(["git", "-C", str(ROOT), "diff", "--quiet", "--", rel])
    if res.returncode != 0:
        raise SystemExit(f"{rel} has uncommitted changes: commit or stash them first (mutants are written "
                         "over the file and `git checkout` must be able to restore it)")


def campaign(rel: str, tests: str, chosen: list[Mutant], timeout: float | None, log, save=lambda: None) -> None:
    """Run every chosen mutant; the file is restored byte for byte afterwards, whatever happens."""
    path = ROOT / rel
    original = path.read_bytes()
    base, secs = run_tests(tests, timeout=600)
    if base != "passed":
        raise SystemExit(f"the unmutated selection does not pass ({base}): {tests}")
    limit = timeout or max(3 * secs, secs + 30)
    signal.signal(signal.SIGTERM, _terminate)  # a `kill` also restores the file (the finally below)
    log(f"{rel}: unmutated run {secs:.1f} s, timeout {limit:.0f} s, {len(chosen)} mutants")
    try:
        for i, m in enumerate(chosen, 1):
            mutated = apply(original, m)
            try:
                ast.parse(mutated)
            except SyntaxError:
                m.outcome = "invalid"
                continue
            path.write_bytes(mutated)
            _drop_bytecode(path)
            res, m.seconds = run_tests(tests, limit)
            m.outcome = {"passed": "survived", "failed": "killed", "timeout": "timeout"}[res]
            log(f"[{i}/{len(chosen)}] {rel}:{m.line} {m.function}: {m.what}: {m.outcome} ({m.seconds:.1f} s)")
            save()  # the results so far, so a run stopped early still leaves its table
    finally:
        path.write_bytes(original)
        _drop_bytecode(path)
    if path.read_bytes() != original:  # pragma: no cover - write_bytes either writes or raises
        raise SystemExit(f"{rel} was not restored: run git checkout -- {rel}")


def write_results(out: Path, name: str, rel: str, tests: str, total: int, chosen: list[Mutant], note: str):
    out.mkdir(parents=True, exist_ok=True)
    counts = {k: sum(m.outcome == k for m in chosen) for k in ("killed", "survived", "timeout", "invalid")}
    record = dict(target=name, file=rel, tests=tests, mutants_total=total, mutants_run=len(chosen),
                  sample=note, counts=counts, mutants=[asdict(m) for m in chosen])
    (out / f"{name}.json").write_text(json.dumps(record, indent=1))
    rows = [f"# {rel}: {counts['killed']} killed, {counts['survived']} survived, {counts['timeout']} timed out "
            f"of {len(chosen)} run ({total} in all; {note})", "", f"tests: `{tests}`", "",
            "| file:line | function | mutation | outcome |", "| --- | --- | --- | --- |"]
    rows += [f"| {rel}:{m.line} | {m.function} | {m.what} | {m.outcome} |" for m in chosen]
    (out / f"{name}.md").write_text("\n".join(rows) + "\n")
    return counts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("target", nargs="?", help="a target name (see --list)")
    p.add_argument("--file", help="a library file (instead of a target name)")
    p.add_argument("--tests", help="pytest arguments of the selection (default: the target's)")
    p.add_argument("--only", action="append", help="only mutants inside this function (repeatable)")
    p.add_argument("--lines", help="only mutants starting on these lines, e.g. 100-130")
    p.add_argument("--what", help="only mutants whose description contains this, e.g. \"drop '+ 1'\"")
    p.add_argument("--sample", type=int, help="run a random sample of this many mutants")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
    p.add_argument("--timeout", type=float, help="seconds per mutant (default 3 x the unmutated run + 30)")
    p.add_argument("--out", default="mutation-results", help="folder of the results (default mutation-results)")
    p.add_argument("--dry-run", action="store_true", help="list the mutants and stop")
    p.add_argument("--list", action="store_true", help="list the targets and stop")
    a = p.parse_args(argv)
    if a.list or not (a.target or a.file):
        for k, (f, t) in TARGETS.items():
            print(f"{k:20s} {f}  [{t}]")
        return 0
    if a.target and a.target not in TARGETS:
        p.error(f"unknown target {a.target!r}; expected one of {', '.join(TARGETS)} (or --file and --tests)")
    rel, tests = TARGETS[a.target] if a.target else (a.file, None)
    tests = a.tests or tests
    if tests is None:
        p.error("--file needs --tests (the pytest selection that covers it)")
    name = a.target or Path(rel).stem
    allm = mutants_of((ROOT / rel).read_text())
    chosen = [m for m in allm if not a.only or m.function in a.only]
    if a.lines:
        lo, hi = (int(x) for x in a.lines.split("-"))
        chosen = [m for m in chosen if lo <= m.line <= hi]
    if a.what:
        chosen = [m for m in chosen if a.what in m.what]
    note = "all"
    if a.sample is not None and a.sample < len(chosen):
        chosen = sorted(random.Random(a.seed).sample(chosen, a.sample), key=lambda m: (m.line, m.col))
        note = f"random sample of {a.sample}, seed {a.seed}"
    if a.only or a.lines or a.what:
        note += f" within {' '.join(a.only or [])} {a.lines or ''} {a.what or ''}".rstrip()
    if a.dry_run:
        for m in chosen:
            print(f"{rel}:{m.line} {m.function}: {m.what}   ->  {m.text[:70]}")
        print(f"{len(chosen)} of {len(allm)} mutants")
        return 0
    _check_clean(rel)
    def save():
        done = [m for m in chosen if m.outcome]
        progress = f"{note}, {len(done)} of {len(chosen)} done"
        return write_results(Path(a.out), name, rel, tests, len(allm), done, progress)

    campaign(rel, tests, chosen, a.timeout, lambda s: print(s, flush=True), save)
    counts = write_results(Path(a.out), name, rel, tests, len(allm), chosen, note)
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
