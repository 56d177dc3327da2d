#!/usr/bin/env python3
"""Turn-around benchmark: the waits a show designer sees, each next to its target.

    python bench/turns.py [--skip help,16,100,1000] [--repeat 3]

Targets (issue 17, on a 2-core machine):

- `nightshow --help` under 0.2 s;
- `nightshow compile shows/singapore16.toml` under 0.6 s, start-up included;
- a 100-drone, 6-formation show (`bench/make_show.py`) under 5 s;
- 1000 drones x 10 minutes under 5 s for the show alone (the contingency
  plan is timed apart: `bench/compile.py` runs it).

The two commands run as child processes; their CPU time (user + system,
from `resource.getrusage`) is printed next to the wall time, since on a
shared machine the wall time mostly measures the other users (the load
average is printed too). Each figure is the best of `--repeat` runs. The
generated shows are compiled in this process: parse plus compile, in CPU
seconds, with the compile's stage shares; "show alone" replaces the
contingency-plan stage by a function returning no plan, in this process
only, and reports the plan's share from the full compile where one is run.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

NIGHTSHOW = [sys.executable, "-c", "import sys; from choreography.cli import main; sys.exit(main())"]


def _child(argv: list[str], repeat: int) -> tuple[float, float]:
    """Best (CPU s, wall s) of `repeat` runs of a child process."""
    best_cpu = best_wall = float("inf")
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        best_cpu, best_wall = min(best_cpu, cpu), min(best_wall, wall)
    return best_cpu, best_wall


def _line(label: str, cpu: float, wall: float, target: float, extra: str = "") -> None:
    verdict = "meets" if cpu <= target else "ABOVE"
    print(f"{label:<44} {cpu:6.2f} s CPU ({wall:6.2f} s wall)  target {target:g} s: {verdict}{extra}")


def _compile_generated(n: int, minutes: float, formations: int, workdir: Path, plan: bool) -> tuple[float, dict]:
    """CPU seconds to parse and compile a generated show, and the compile's stages."""
    import choreography.compile as compile_module
    from choreography.source import parse_show
    from make_show import make_show

    path = workdir / f"gen{n}.toml"
    path.write_text(make_show(n, minutes, formations))
    times = compile_module.StageTimes(clock=time.process_time)
    original = compile_module._contingency
    if not plan:
        compile_module._contingency = lambda src, show, report: None
    try:
        c0 = time.process_time()
        compile_module.compile_show(parse_show(path), times=times)
        cpu = time.process_time() - c0
    finally:
        compile_module._contingency = original
    return cpu, times.seconds


def _stages(seconds: dict, total: float) -> str:
    top = sorted(seconds.items(), key=lambda kv: -kv[1])[:4]
    return "; " + ", ".join(f"{k} {v:.2f} s ({100 * v / total:.0f}%)" for k, v in top)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip", default="", help="comma-separated: help, 16, 100, 1000, plan100")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {os.cpu_count()} CPUs")
    if "help" not in skip:
        cpu, wall = _child(NIGHTSHOW + ["--help"], args.repeat)
        _line("nightshow --help", cpu, wall, 0.2)
    if "16" not in skip:
        with tempfile.TemporaryDirectory() as tmp:
            cpu, wall = _child(NIGHTSHOW + ["compile", "shows/singapore16.toml", "-o", str(Path(tmp) / "s.nshow")],
                               args.repeat)
        _line("nightshow compile shows/singapore16.toml", cpu, wall, 0.6)
        # Where its time goes, in this process: start-up imports, the show, the contingency plan.
        code = ("import time, resource; t = time.process_time(); import choreography.compile, choreography.source, "
                "choreography.showfile; print(time.process_time() - t)")
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=ROOT)
        imports = float(out.stdout)
        from choreography.compile import StageTimes, compile_show
        from choreography.source import parse_show

        times = StageTimes(clock=time.process_time)
        c0 = time.process_time()
        compile_show(parse_show(ROOT / "shows" / "singapore16.toml"), times=times)
        total = time.process_time() - c0
        plan = times.seconds.get("contingency", 0.0)
        print(f"  of which: imports {imports:.2f} s, the show {total - plan:.2f} s, the contingency plan {plan:.2f} s "
              f"CPU (in-process){_stages({k: v for k, v in times.seconds.items() if k != 'contingency'}, total)}")
    with tempfile.TemporaryDirectory() as tmp:
        for n, minutes, formations, target in ((100, 3.0, 6, 5.0), (1000, 10.0, 20, 5.0)):
            if str(n) in skip:
                continue
            t0 = time.perf_counter()
            cpu, seconds = _compile_generated(n, minutes, formations, Path(tmp), plan=False)
            wall = time.perf_counter() - t0
            _line(f"{n} drones x {minutes:g} min, {formations} formations, show alone", cpu, wall, target,
                  _stages(seconds, cpu))
            if n == 100 and f"plan{n}" not in skip:
                t0 = time.perf_counter()
                cpu, seconds = _compile_generated(n, minutes, formations, Path(tmp), plan=True)
                wall = time.perf_counter() - t0
                plan = seconds.get("contingency", 0.0)
                _line(f"{n} drones, with the contingency plan", cpu, wall, target,
                      f"; the plan {plan:.2f} s ({100 * plan / cpu:.0f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
