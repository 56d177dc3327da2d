#!/usr/bin/env python3
"""A small mutation tester: change one thing in the safety code, run the tests that guard it, repeat.

    python dev/mutate.py onboard/detection.py -- tests/onboard/test_fleet.py -k "matrix or imu"
    python dev/mutate.py onboard/vehicle.py --functions _safety,_react -- tests/onboard/test_fleet.py

Mutations (one per run, on the AST, in the named functions or the whole module):
- a comparison flipped at its boundary (< and <=, > and >=) or negated (== and !=);
- a number constant changed (n to n + 1 for integers, x to x / 2 for floats);
- `&` and `|` swapped, a `~` or `not` dropped;
- a call statement removed (a precaution, a counter update that is never made).

A mutant is killed when the test command fails. The file is restored after every run (and on Ctrl-C).
mutmut would do the same over the whole suite; this runs only the named tests, so a pass over a module
takes minutes, not hours.
"""

from __future__ import annotations

import argparse
import ast
import copy
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
             ast.NotEq: ast.Eq}


def _in_functions(tree: ast.AST, names: set[str] | None):
    """Yield the nodes to mutate: inside the named functions, or all."""
    if not names:
        yield from ast.walk(tree)
        return
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name in names:
            yield from ast.walk(node)


def mutants(source: str, names: set[str] | None, want=None):
    """Yield (description, mutated source) pairs; the source is None for a mutant `want(i)` declines.

    Writing a mutant's source takes a parse and an unparse of the module: for a module of a thousand lines
    that is a CPU second or more on a loaded machine, so mutants that are not run (`--only`, `--skip`) are
    described without being written.
    """
    tree = ast.parse(source)
    sites = []
    for node in _in_functions(tree, names):
        if isinstance(node, ast.Compare):
            for i, op in enumerate(node.ops):
                if type(op) in _CMP_SWAP:
                    sites.append((node, ("cmp", i)))
        elif isinstance(node, ast.Constant) and type(node.value) in (int, float) and not isinstance(node.value, bool):
            sites.append((node, ("num",)))
        elif isinstance(node, ast.BinOp) and isinstance(node.op, (ast.BitAnd, ast.BitOr)):
            sites.append((node, ("bool",)))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Invert, ast.Not)):
            sites.append((node, ("unary",)))
        elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
            sites.append((node, ("drop",)))
    order = [n for n in _in_functions(tree, names)]
    for k, (node, kind) in enumerate(sites):
        line = getattr(node, "lineno", 0)
        if kind[0] == "cmp":
            op = node.ops[kind[1]]
            desc = f"line {line}: {type(op).__name__} -> {_CMP_SWAP[type(op)].__name__}"
        elif kind[0] == "num":
            v = node.value
            desc = f"line {line}: {v!r} -> {v + 1 if isinstance(v, int) else v / 2!r}"
        elif kind[0] == "bool":
            new = ast.BitOr if isinstance(node.op, ast.BitAnd) else ast.BitAnd
            desc = f"line {line}: {type(node.op).__name__} -> {new.__name__}"
        elif kind[0] == "unary":
            desc = f"line {line}: dropped {type(node.op).__name__}"
        else:
            desc = f"line {line}: removed call {ast.unparse(node.value)[:60]}"
        if want is not None and not want(k):
            yield desc, None
            continue
        t2 = ast.parse(source)
        target = [n for n in _in_functions(t2, names)][order.index(node)]
        if kind[0] == "cmp":
            target.ops[kind[1]] = _CMP_SWAP[type(target.ops[kind[1]])]()
        elif kind[0] == "num":
            v = target.value
            target.value = v + 1 if isinstance(v, int) else v / 2
        elif kind[0] == "bool":
            target.op = ast.BitOr() if isinstance(target.op, ast.BitAnd) else ast.BitAnd()
        elif kind[0] == "unary":
            _replace(t2, target, target.operand)
        else:
            _replace(t2, target, ast.Pass())
        try:
            yield desc, ast.unparse(ast.fix_missing_locations(t2))
        except Exception:                   # noqa: BLE001 - an unprintable mutant is skipped
            continue


def _replace(tree: ast.AST, old: ast.AST, new: ast.AST) -> None:
    for parent in ast.walk(tree):
        for field, value in ast.iter_fields(parent):
            if value is old:
                setattr(parent, field, copy.copy(new) if not isinstance(new, ast.Pass) else new)
                return
            if isinstance(value, list):
                for i, item in enumerate(value):
                    if item is old:
                        value[i] = new
                        return


def main() -> int:
    argv = sys.argv[1:]
    if "--" not in argv:
        print(__doc__)
        return 2
    cut = argv.index("--")
    parser = argparse.ArgumentParser()
    parser.add_argument("module")
    parser.add_argument("--functions", help="comma-separated function names (default: the whole module)")
    parser.add_argument("--limit", type=int, default=0, help="at most this many mutants (0: all)")
    parser.add_argument("--skip", type=int, default=0, help="skip the first this many mutants")
    parser.add_argument("--only", help="comma-separated mutant numbers (from 0, in the order listed) to run")
    parser.add_argument("--list", action="store_true", help="list the mutants with their numbers and stop")
    parser.add_argument("--timeout", type=float, default=900.0, help="wall seconds a test run may take")
    args = parser.parse_args(argv[:cut])
    # A base directory of its own: pytest prunes old numbered temporary directories, and another pytest run on
    # the machine must not remove this one's (a mutant "killed" by a missing file would be a false kill).
    base = Path(tempfile.mkdtemp(prefix="mutate-"))
    test_cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", f"--basetemp={base}/run",
                *argv[cut + 1:]]
    path = Path(args.module)
    original = path.read_text()
    names = set(args.functions.split(",")) if args.functions else None
    only = {int(k) for k in args.only.split(",")} if args.only else set()
    killed, survived = 0, []
    t0 = time.time()
    try:
        def wanted(i: int) -> bool:
            return (not args.list and i >= args.skip and (not args.only or i in only)
                    and not (args.limit and i >= args.skip + args.limit))

        for i, (desc, text) in enumerate(mutants(original, names, wanted)):
            if args.list:
                print(f"{i:4d} {desc}")
                continue
            if args.limit and i >= args.skip + args.limit:
                break
            if text is None:
                continue
            path.write_text(text)
            try:
                # No bytecode written: a mutant of the same size written within the same second as the
                # last one must not run from a stale cache.
                res = subprocess.run(test_cmd, capture_output=True, text=True, timeout=args.timeout,
                                     env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
            except subprocess.TimeoutExpired:              # a mutant that hangs the tests is caught by them
                killed += 1
                print(f"killed   {path}: {desc} (timed out)", flush=True)
                continue
            if res.returncode == 0:
                survived.append(desc)
                print(f"SURVIVED {path}: {desc}", flush=True)
            else:
                killed += 1
                # The first failure's line, so that each kill can be checked to be the test's verdict.
                why = next((ln for ln in res.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))), "")
                print(f"killed   {path}: {desc}  [{why[:150]}]", flush=True)
    finally:
        path.write_text(original)
    if args.list:
        return 0
    total = killed + len(survived)
    print(f"{path}: {killed} of {total} mutants killed, {len(survived)} survived ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
