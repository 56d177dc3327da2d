#!/usr/bin/env python3
"""Ground-station benchmark: one dashboard update at 32, 254 and 1000 drones; latency; the page in Chromium.

    python bench/gcs.py [--sizes 32,254,1000] [--baseline REV] [--previous REV] [--no-page] [--cache DIR]
                        [--show N=FILE]

1. Server-side cost of one full dashboard update (N statuses taken in, then
   the redraw: the statuses taken in, health, alarms, board payload, commands, the selected drone,
   the batched fleet scene) with N drones, in this thread's CPU time (and
   wall time, mostly waiting on a loaded machine): the mean of 50 updates, so
   that what is refreshed at 1-2 Hz counts where it falls. Side by side with
   the dashboard as it was at git revisions --previous (default: before the
   statuses were batched) and --baseline (default: before
   issue 16), each loaded from git into this process; and the fleet scene as
   one batched node against the naive one node per drone. No browser is
   connected: this is the server's share. --show N=FILE flies a compiled
   show of N drones of one's own (a generated one that does not compile).
2. 32 drones sending status at 10 Hz over loopback sockets to a running
   ground station: the time from a status being sent to the redraw that puts
   it in the scene (median and 95th percentile).
3. The page with 1000 drones (a scripted fleet at 10 Hz) in headless
   Chromium at 1280x800, today's dashboard and --previous's (and with
   --page-baseline the one before issue 16): the main
   thread's long tasks (over 50 ms) and frame gaps over 10 s while the
   updates stream, and for today's the time from a click on a table row to
   the row marked and to the drone's details shown (after the server heard
   of it and redrew).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# This file's own folder comes first on sys.path, where `gcs` would be this script: put the project first.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(ROOT))

from choreography.compile import compile_show  # noqa: E402
from choreography.source import parse_show  # noqa: E402
from gcs.app import GroundStation  # noqa: E402
from link import _dialect as d  # noqa: E402
from link.clock import SystemClock  # noqa: E402
from link.keys import MasterKey  # noqa: E402
from link.mavlink import MavCodec  # noqa: E402
from link.udp import DroneEndpoint  # noqa: E402

def _load_make_show():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_show", ROOT / "bench" / "make_show.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.make_show


make_show = _load_make_show()

MASTER = MasterKey(1, bytes(range(32)))


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(n: int, t: float, p, show_hash=(0,) * 8, flags: int = 0) -> object:
    return d.MAVLink_ns_fleet_status_message(int(t * 1000), int(p[0] * 1000), int(p[1] * 1000), int(p[2] * 1000),
                                             0, 0xABCDEF01, d.NS_LL_ARMED | d.NS_LL_PREFLIGHT_OK | flags, 0, 24000,
                                             30, d.NS_MODE_PATH, 18, 6, 0, list(show_hash))


_CODEC = MavCodec(1)


def _received(msgs: list) -> list:
    """The messages as the link hands them to the station: packed into their MAVLink 2 frames and parsed
    back (the drones' and the link's work, done before the clock starts)."""
    return _CODEC.parse(b"".join(_CODEC.pack(m) for m in msgs)).messages


def _hash(show) -> list[int]:
    """The first 8 bytes of the show's hash, as the drones flying it report them."""
    return list(bytes.fromhex(show.source_sha256)[:8])


BASELINE = "a156263"
"""The main revision before issue 16 (the dashboard the issue measured)."""
PREVIOUS = "db84010"
"""The main revision before the statuses were taken in one batch per update and viser's per-write cast
was skipped (the last round's dashboard: 2.0 ms at 32 drones, 8.8 ms at 1000)."""


def load_baseline(rev: str):
    """The `gcs` package at git revision `rev`, imported as `gcs_<rev>` (None when git cannot give it)."""
    import importlib
    import subprocess

    alias = "gcs_" + "".join(c if c.isalnum() else "_" for c in rev)
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", rev, "gcs/"],
                           capture_output=True, text=True)
    if names.returncode != 0 or not names.stdout.strip():
        return None
    tmp = Path(tempfile.mkdtemp(prefix="gcs-before-"))
    for name in names.stdout.split():
        res = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{name}"], capture_output=True)
        if res.returncode != 0:
            return None
        dest = tmp / alias / Path(name).relative_to("gcs")
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(res.stdout)
    sys.path.insert(0, str(tmp))
    return importlib.import_module(f"{alias}.app")


def _flying(show, rng, t_show: float = 40.0) -> np.ndarray:
    """Every drone where the show has it at `t_show`, with 5 cm of noise: a fleet in flight."""
    from gcs.plan import FleetPlan

    if getattr(show, "_bench_plan", None) is None:
        object.__setattr__(show, "_bench_plan", FleetPlan(show))
    return show._bench_plan.positions(np.full(show.n_drones, t_show)) + rng.normal(0.0, 0.05, (show.n_drones, 3))


class UpdateClock:
    """The station's clock in the update-cost runs: it moves 0.1 s per update (`step`), as at the
    station's 10 Hz, however long an update takes on a loaded machine (what is refreshed at 1-2 Hz then
    falls where it does in flight)."""

    def __init__(self):
        self._t, self._utc0 = time.monotonic(), time.time() - time.monotonic()

    def now(self) -> float:
        return self._t

    def utc(self) -> float:
        return self._utc0 + self._t

    def step(self, dt: float = 0.1) -> None:
        self._t += dt


def _before_16(app) -> bool:
    """Whether an app module is the dashboard before issue 16 (its schedule a `Schedule` of its own)."""
    return hasattr(app, "Schedule")


def _show_time(gs) -> float:
    """The show time now by the schedule the station accepted (40 s when there is none)."""
    if hasattr(gs.registry, "schedule"):
        sched = gs.registry.schedule
    else:                                                   # the dashboard before issue 16
        sched = (gs.schedule.t1, gs.schedule.t2) if gs.schedule.t1 is not None else None
    return float(gs.show.segments.show_time(gs.clock.utc(), *sched)) if sched else 40.0


def _schedule(gs, mod=None) -> None:
    """A take-off accepted 40 s (and the path's start 38 s) ago: the fleet is flying its show."""
    t1 = gs.clock.utc() - 40.0
    t2 = t1 + gs.show.segments.takeoff_end_s + 2.0
    if mod is None:
        gs.registry.schedule = (t1, t2)
    else:
        gs.schedule = mod.Schedule(t1, t2)


def _timed(gs, n: int, rng, repeats: int = 50, flags: int = 0) -> tuple[float, float, float, float]:
    """(mean ms of ingest + redraw, mean ms of the redraw alone, mean ms of this thread's CPU for both, median
    ms of that CPU) over `repeats` updates. The redraw takes in the statuses handed over before it where
    the station batches them (today's: `take_statuses`); the wall time "taking in" is the hand-over.

    The mean is the headline: what is refreshed at 1-2 Hz (the selected drone's numbers, plots, radios)
    costs on one update in five or ten, and a median would leave it out.
    """
    full, redraw, cpu = [], [], []
    h = _hash(gs.show)
    for r in range(repeats):
        # The statuses are built first, as the link hands them over: making and parsing pymavlink messages
        # is the drones' and the link's work, not the station's. The station's share starts at the
        # hand-over (`_on_message`, once per status, as the link calls it).
        pos = _flying(gs.show, rng, _show_time(gs))
        gs.clock.step()
        msgs = _received([_status(k, gs.clock.utc(), pos[k - 1], h, flags) for k in range(1, n + 1)])
        take = gs._on_message
        c0, t0 = time.thread_time(), time.perf_counter()
        for k, m in enumerate(msgs, 1):
            take(k, m, 0)
        t1 = time.perf_counter()
        gs.redraw()
        t2, c2 = time.perf_counter(), time.thread_time()
        full.append(t2 - t0)
        redraw.append(t2 - t1)
        cpu.append(c2 - c0)
    return (float(np.mean(full)) * 1e3, float(np.mean(redraw)) * 1e3, float(np.mean(cpu)) * 1e3,
            float(np.median(cpu)) * 1e3)


def _ack_half(gs, n: int) -> None:
    """A pre-flight check sent to every drone, half of them answered: a command line to keep up to date."""
    pending = gs.registry.new_command("preflight_check", tuple(range(1, n + 1)))
    for k in range(1, n + 1, 2):
        gs.registry.on_ack(k, d.MAVLink_ns_command_ack_message(pending.seq, d.NS_CMD_PREFLIGHT_CHECK,
                                                               d.NS_RESULT_ACCEPTED, b""))


def update_cost(n: int, show, others) -> None:
    """One line per fleet size: today's update (and with every drone in alarm), then `others`' (label,
    module) updates side by side, and the fleet scene batched against one node per drone."""
    async def main():
        rng = np.random.default_rng(0)
        pos = _flying(show, rng, 40.0)
        h = _hash(show)

        async def started(cls, mod=None):
            gs = cls(show, MASTER, UpdateClock(), [("127.0.0.1", 0)], http_port=_port())
            await gs.start()
            _schedule(gs, mod)
            for k in range(1, n + 1):
                gs.registry.on_status(k, _status(k, gs.clock.utc(), pos[k - 1], h))
            if mod is None:                                  # not the dashboard before issue 16:
                gs.h_drone.h_select.value = "1"              # a selected drone: its details and plots are drawn
                _ack_half(gs, n)
            gs.redraw()
            return gs

        gs = await started(GroundStation)
        _timed(gs, n, rng, repeats=10)                  # warm (each variant alike): first calls, caches
        ours, ours_redraw, ours_cpu, ours_med = _timed(gs, n, rng)
        alarm, _, alarm_cpu, _ = _timed(gs, n, rng, flags=d.NS_LL_RTK_LOST)     # every drone warns: N alarms
        _timed(gs, n, rng, repeats=3)                                          # and the alarms clear
        # Naive scene: one node per drone, each moved on every update.
        nodes = [gs.server.scene.add_icosphere(f"naive/{k}", radius=0.3, position=(0.0, 0.0, 0.0))
                 for k in range(n)]
        t0 = time.perf_counter()
        for _ in range(5):
            for node in nodes:
                node.position = tuple(rng.uniform(-30, 30, 3))
        naive = (time.perf_counter() - t0) / 5
        # The batched scene, every drone moved at every draw (an unchanged fleet sends nothing at all).
        import dataclasses

        snap = gs.monitor.last
        moved = [dataclasses.replace(snap, p=snap.p + rng.normal(0.0, 0.05, snap.p.shape)) for _ in range(20)]
        t0 = time.perf_counter()
        for s in moved:
            gs._draw_fleet(s)
        batched = (time.perf_counter() - t0) / 20
        gs.close()
        old = ""
        for label, mod in others:
            og = await started(mod.GroundStation, mod if _before_16(mod) else None)
            _timed(og, n, rng, repeats=10)
            then, then_redraw, then_cpu, then_med = _timed(og, n, rng)
            og.close()
            old += (f"; {label}: {then_cpu:.1f} ms CPU (median {then_med:.1f}; wall {then:.1f} ms, "
                    f"{then_redraw:.1f} ms redraw), {then_cpu / ours_cpu:.1f}x ours")
        # The headline figure is this thread's CPU time: on a loaded machine the wall time is mostly waiting.
        print(f"{n} drones: one full dashboard update {ours_cpu:.1f} ms (CPU, mean of 50; median {ours_med:.1f}; "
              f"wall {ours:.1f} ms, {ours_redraw:.1f} ms redraw, {ours - ours_redraw:.1f} ms handing over {n} statuses)"
              f"{old}; every drone in alarm {alarm_cpu:.1f} ms CPU (wall {alarm:.1f} ms); fleet scene alone "
              f"{batched * 1e3:.2f} ms as one batched node vs {naive * 1e3:.1f} ms as {n} nodes "
              f"({naive / batched:.0f}x); load average {os.getloadavg()[0]:.1f}", flush=True)

    asyncio.run(main())


def latency(show) -> None:
    async def main():
        clock = SystemClock()
        gs = GroundStation(show, MASTER, clock, [("127.0.0.1", 0)], http_port=_port())
        await gs.start()
        samples: list[float] = []
        original = gs._draw_fleet

        def measured(snap):
            original(snap)
            now = time.time()
            for n, v in gs.registry.drones.items():
                if v.history and (n, v.history[-1].utc_ms) not in seen:
                    seen.add((n, v.history[-1].utc_ms))
                    samples.append(now - v.history[-1].utc_ms / 1000.0)

        seen: set = set()
        gs._draw_fleet = measured
        stop = asyncio.Event()
        task = asyncio.create_task(gs.run(stop))
        drones = [DroneEndpoint(MASTER.derive(k), clock, gs.link_addrs, bind_host="127.0.0.1") for k in range(1, 33)]
        for dr in drones:
            await dr.start()
        while any(gs.endpoint.session_of(k) is None for k in range(1, 33)):    # every drone's handshake
            await asyncio.sleep(0.01)
        for step in range(50):                       # 5 s at 10 Hz
            for k, dr in enumerate(drones, 1):
                dr.send([_status(k, time.time(), (k, 0.0, 20.0), _hash(show))])
            await asyncio.sleep(0.1)
        stop.set()
        await task
        for dr in drones:
            dr.close()
        a = np.array(samples) * 1e3
        print(f"32 drones x 10 Hz: telemetry-to-scene latency median {np.median(a):.0f} ms, "
              f"95th percentile {np.percentile(a, 95):.0f} ms, max {a.max():.0f} ms over {len(a)} statuses "
              "(redraw every 100 ms: a status waits for the next one)")

    asyncio.run(main())


PAGE_JS = """() => new Promise(done => {
    const long = []; const gaps = []; let last = performance.now();
    const obs = new PerformanceObserver(l => l.getEntries().forEach(e => long.push(e.duration)));
    obs.observe({entryTypes: ['longtask']});
    function frame(t) { gaps.push(t - last); last = t; if (gaps.length < 100000) requestAnimationFrame(frame); }
    requestAnimationFrame(frame);
    setTimeout(() => { obs.disconnect(); done({long, gaps}); }, 10000);
})"""


CLICK_JS = """n => new Promise(done => {
    // Click the table row of drone n; time (page clock) until the row is marked selected and until the
    // drone panel shows that drone's details (the server's next update after it heard of the click).
    const row = document.querySelector('.ns-row[data-drone="' + n + '"]');
    const t0 = performance.now();
    row.click();
    let marked = null;
    const shown = () => Array.from(document.querySelectorAll("b")).some(b => b.textContent === "drone " + n);
    (function poll() {
        const t = performance.now() - t0;
        if (marked === null && document.querySelector('.ns-row.sel[data-drone="' + n + '"]')) marked = t;
        if (shown()) done({row: marked, details: t});
        else if (t > 10000) done({row: marked, details: null});
        else setTimeout(poll, 2);
    })();
})"""


def page(show, variants) -> None:
    """The page with 1000 drones in Chromium: long tasks, frame gaps, a row's click to the drone's details.

    Args:
        show: the compiled show.
        variants: (label, app module or None for today's).
    """
    import threading

    from playwright.sync_api import sync_playwright

    from gcs.plan import FleetPlan

    plan = FleetPlan(show)
    args = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run", "--disable-quic"]
    for label, app in variants:
        old = _before_16(app)
        mod = app if old else None
        port = _port()
        state: dict = {}
        done = threading.Event()

        async def serve():
            cls = GroundStation if app is None else app.GroundStation
            gs = cls(show, MASTER, SystemClock(), [("127.0.0.1", 0)], http_port=port)
            await gs.start()
            _schedule(gs, mod)
            t1, t2 = gs.registry.schedule if mod is None else (gs.schedule.t1, gs.schedule.t2)
            nums = np.arange(1, show.n_drones + 1)
            state["gs"] = gs
            while not done.is_set():
                st = np.full(show.n_drones, float(show.segments.show_time(time.time(), t1, t2)))
                pos = plan.positions(st, nums)
                for k in range(show.n_drones):
                    gs.registry.on_status(k + 1, _status(k + 1, time.time(), pos[k], _hash(show)))
                gs.redraw()
                await asyncio.sleep(0.1)
            gs.close()

        th = threading.Thread(target=lambda: asyncio.run(serve()), daemon=True)
        th.start()
        while "gs" not in state:
            time.sleep(0.05)
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=args)
            pg = b.new_page(viewport={"width": 1280, "height": 800})
            pg.goto(getattr(state["gs"], "url", None) or f"http://127.0.0.1:{port}")     # with its token
            pg.wait_for_timeout(5000)
            r = pg.evaluate(PAGE_JS)
            clicks, shown = [], []
            if not old:
                gs = state["gs"]
                for k in range(10):
                    row = pg.locator(".ns-row").nth(k)
                    n = int(row.get_attribute("data-drone"))
                    t0 = time.perf_counter()
                    got = pg.evaluate(CLICK_JS, n)                   # clicks, then waits for the panel
                    clicks.append(time.perf_counter() - t0 if gs.selected() == n else float("nan"))
                    shown.append(got)
            b.close()
        done.set()
        th.join(timeout=30)
        gaps = np.array(r["gaps"][1:]) if len(r["gaps"]) > 1 else np.zeros(1)
        extra = ""
        if shown:
            rows = np.array([g["row"] if g["row"] is not None else np.nan for g in shown])
            panel = np.array([g["details"] if g["details"] is not None else np.nan for g in shown])
            extra = (f"; a click on a table row: the row marked in {np.nanmedian(rows):.0f} ms median, the drone's "
                     f"details shown in {np.nanmedian(panel):.0f} ms median (max {np.nanmax(panel):.0f}, "
                     f"{int(np.isnan(panel).sum())} of {len(panel)} not within 10 s), the server told in "
                     f"{np.nanmedian(clicks) * 1e3:.0f} ms (by the time the page showed it)")
        print(f"page, {show.n_drones} drones, {label}: {len(r['long'])} long tasks in 10 s (longest "
              f"{max(r['long'], default=0):.0f} ms, {sum(r['long']) / 100:.0f}% of the time), {len(r['gaps']) / 10:.0f} frames/s, frame gap median "
              f"{np.median(gaps):.0f} ms, 95th percentile {np.percentile(gaps, 95):.0f} ms{extra}", flush=True)


def _compiled(n: int, tmp: Path, cache: Path | None):
    """The benchmark's show of `n` drones, compiled (or read from `cache`, keyed on its source's hash)."""
    import hashlib

    from choreography.showfile import read_show, write_show

    source = make_show(n, 2.0, 3)
    path = tmp / f"g{n}.toml"
    path.write_text(source)
    if cache is None:
        return compile_show(parse_show(path))
    kept = cache / f"g{n}-{hashlib.sha256(source.encode()).hexdigest()[:12]}.nshow"
    if kept.exists():
        return read_show(kept)
    show = compile_show(parse_show(path))
    cache.mkdir(parents=True, exist_ok=True)
    write_show(show, kept)
    return show


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="32,254,1000")
    parser.add_argument("--baseline", default=BASELINE, help="git revision of the dashboard to compare with")
    parser.add_argument("--previous", default=PREVIOUS,
                        help="a second git revision to compare with ('' for none)")
    parser.add_argument("--no-page", action="store_true", help="skip the Chromium page measurement")
    parser.add_argument("--page-only", action="store_true", help="only the Chromium page measurement (1000 drones)")
    parser.add_argument("--page-baseline", action="store_true",
                        help="measure the page of the dashboard before issue 16 too (its frames take seconds)")
    parser.add_argument("--cache", type=Path, default=None,
                        help="keep the compiled shows here (g<N>-<source hash>.nshow) and reuse them")
    parser.add_argument("--show", action="append", default=[], metavar="N=FILE",
                        help="use this compiled show for the fleet of N drones instead of generating one")
    args = parser.parse_args()
    from choreography.showfile import read_show

    given = {}
    for item in args.show:
        n, _, path = item.partition("=")
        if not n.isdigit() or not path:
            print(f"--show {item}: expected N=FILE (a compiled .nshow of N drones)", file=sys.stderr)
            return 2
        given[int(n)] = Path(path)
    others = []                                        # (label, app module, revision) compared with today's
    for name, rev, missing in (("previous", args.previous, "revision {} not available from git"),
                               ("before issue 16", args.baseline,
                                "baseline {} not available from git: today's figures only")):
        mod = load_baseline(rev) if rev else None
        if mod is not None:
            others.append((f"{name} ({rev})", mod, rev))
        elif rev:
            print(missing.format(rev))
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            if n in given:
                show = read_show(given[n])
                if show.n_drones != n:
                    print(f"--show {n}={given[n]}: the show has {show.n_drones} drones", file=sys.stderr)
                    return 2
                print(f"{n} drones: show {given[n].name} ({show.name!r})", flush=True)
            else:
                show = _compiled(n, Path(tmp), args.cache)
            if not args.page_only:
                update_cost(n, show, [(label, mod) for label, mod, _ in others])
            if n == 32 and not args.page_only:
                latency(show)
            if n == 1000 and not args.no_page:
                page(show, [("today", None)] + [(label, mod) for label, mod, rev in others
                                                if rev != args.baseline or args.page_baseline])
    return 0


if __name__ == "__main__":
    sys.exit(main())
