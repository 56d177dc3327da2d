"""Shared fixtures: small show sources written on the fly."""

from __future__ import annotations

import fcntl
import os
import pickle
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BASE_SHOW = """\
[show]
name = "test"
drones = {drones}
origin = {{ lat = 1.2793553, lon = 103.8622635, amsl = 5.0 }}
rate = 10

[vehicle]
max_speed_xy = 6.0
max_speed_up = 2.5
max_speed_down = 2.0
max_accel = 3.0
max_jerk = 10.0
endurance = 1500

[safety]
min_separation = 1.5
min_altitude = 2.5

[geofence]
performance = [80, 80, 60]
soft = [100, 100, 70]
hard = [150, 150, 80]

[takeoff]
altitude = 10
home = {{ kind = "grid", rows = {rows}, cols = {cols}, spacing = 3.0, center = [0, -20, 0] }}
"""


# Tests that run real processes or servers against the wall clock (rehearsals at a clock speed, drone
# processes, the browser, Dask and process pools). Under `make test` (pytest-xdist, one worker per core)
# they all run one after another on one worker, while the other worker runs the CPU-bound tests beside
# them: the load they see is the loaded machine they must pass on anyway, never each other.
REAL_TIME_MODULES = (
    "tests/browser/",
    "tests/gcs/test_rehearse.py",
    "tests/gcs/test_networks.py",
    "tests/gcs/test_drone_processes.py",
    "tests/gcs/test_access.py",
    "tests/gcs/test_command.py",
    "tests/onboard/test_montecarlo.py",
    "tests/onboard/nmpc/test_study.py",
)

# The order work goes out to the workers (`make test` passes --no-loadscope-reorder, so xdist hands out
# the groups in collection order): the real-time group first, as it is the longest, then the modules
# whose tests emulate whole shows, so that no long test is the last one left running on one worker
# while the other waits.
FIRST = (
    REAL_TIME_MODULES,
    ("tests/onboard/test_fleet.py",),
    ("tests/onboard/nmpc/", "tests/onboard/test_live.py", "tests/choreography/test_compile.py"),
)


def _path(item) -> str:
    return Path(str(item.fspath)).resolve().relative_to(ROOT).as_posix()


def _group(item, path: str) -> str | None:
    """The pytest-xdist group of `item`: None runs it on whichever worker is free.

    A module that sets `WORKER_FIXTURES` (names of its module fixtures too costly to build twice) spreads
    over the workers: a test that uses one of them runs on the worker of that fixture's group (the first
    such name it uses decides), any other test wherever there is room; its cheap or run-wide cached
    fixtures (`_compiled_once`) are built on each worker that needs them. Every other module is a group of
    its own, so that its module fixtures (most compile a show) are built on one worker only."""
    if path.startswith(REAL_TIME_MODULES):
        return "real_time"
    shared = getattr(getattr(item, "module", None), "WORKER_FIXTURES", None)
    if shared is None:
        return path
    need = [name for name in shared if name in getattr(item, "fixturenames", ())]
    return f"{path}::{need[0]}" if need else None


def _rank(path: str) -> int:
    return next((k for k, prefixes in enumerate(FIRST) if path.startswith(prefixes)), len(FIRST))


def pytest_collection_modifyitems(config, items):
    paths = {id(item): _path(item) for item in items}
    for item in items:
        group = _group(item, paths[id(item)])
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    # A stable sort by module rank: each module's tests stay together and in their order.
    items.sort(key=lambda item: _rank(paths[id(item)]))


def _compiled_once(tmp_path_factory, name: str, source: Path):
    """`source` compiled once for the whole run, shared by every pytest-xdist worker.

    The first worker to ask compiles (the others wait on the lock) and leaves the show pickled beside the
    workers' temporary directories; without xdist this is a plain compile."""
    from choreography.compile import compile_show
    from choreography.showfile import write_atomic
    from choreography.source import parse_show

    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return compile_show(parse_show(source))
    root = tmp_path_factory.getbasetemp().parent    # shared by the workers of this run, and by them only
    done = root / f"{name}.pickle"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if done.exists():
            return pickle.loads(done.read_bytes())
        show = compile_show(parse_show(source))
        write_atomic(done, pickle.dumps(show))
        return show


def show_text(formations: str, drones: int = 4, rows: int = 2, cols: int = 2) -> str:
    """A complete show source: the base tables plus the given [[formation]] text."""
    return BASE_SHOW.format(drones=drones, rows=rows, cols=cols) + "\n" + textwrap.dedent(formations)


@pytest.fixture(scope="session")
def singapore16(tmp_path_factory):
    """The bundled 16-drone show, compiled once for the whole run (with its contingency plan)."""
    return _compiled_once(tmp_path_factory, "singapore16", ROOT / "shows" / "singapore16.toml")


@pytest.fixture(scope="session")
def walls_tight(tmp_path_factory):
    """`tests/data/walls_tight.toml` compiled once: 24 drones at exactly min_separation in walls and a ring."""
    return _compiled_once(tmp_path_factory, "walls_tight", ROOT / "tests" / "data" / "walls_tight.toml")


@pytest.fixture(scope="session")
def simple4(tmp_path_factory):
    """`SIMPLE_FORMATIONS` on the base show compiled once for the whole run: 4 drones, over about 65 s."""
    path = tmp_path_factory.mktemp("simple4") / "simple4.toml"
    path.write_text(show_text(SIMPLE_FORMATIONS))
    return _compiled_once(tmp_path_factory, "simple4", path)


@pytest.fixture(scope="session")
def singapore16_file(singapore16, tmp_path_factory) -> Path:
    """The compiled bundled show written to a `.nshow` file once for the session."""
    from choreography.showfile import write_show

    path = tmp_path_factory.mktemp("shows") / "singapore16.nshow"
    write_show(singapore16, path)
    return path


@pytest.fixture
def write_show(tmp_path):
    """Write a show source into tmp_path and return its path."""

    def _write(formations: str, name: str = "show.toml", **kw) -> Path:
        path = tmp_path / name
        path.write_text(show_text(formations, **kw))
        return path

    return _write


SIMPLE_FORMATIONS = """\
[[formation]]
name = "square"
at = 20.0
hold = 5.0
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15], plane = "xz" }
lights = { color = "#ff0000", fade = 1.0 }

[[formation]]
name = "line"
at = 35.0
hold = 5.0
shape = { kind = "line", length = 12.0, center = [0, 0, 20] }
lights = { gradient = ["#0000ff", "#ffffff"], axis = "x" }
"""
