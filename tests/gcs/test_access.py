"""The dashboard's gate: the per-run token and the Origin check, as a pure decision and on a real server."""

from __future__ import annotations

import asyncio
import re
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from gcs.access import COOKIE_PREFIX, DashboardAccess
from gcs.errors import GcsError
from tests.browser.conftest import free_port, serving, wait
from tests.conftest import ROOT

TOKEN = "t0k3n-Abc_123456789012345678901234"


def _check(access, path="/", **headers):
    return access.check(path, {k.replace("_", "-"): v for k, v in headers.items()})


def test_page_needs_the_token_and_the_token_becomes_a_cookie():
    a = DashboardAccess("127.0.0.1", TOKEN)
    assert _check(a, "/", Host="127.0.0.1:8080").status == 403
    assert "needs its token" in _check(a, "/", Host="127.0.0.1:8080").reason
    v = _check(a, f"/?token={TOKEN}", Host="127.0.0.1:8080")
    assert v.status == 303 and v.location == "/"                   # the token leaves the address bar
    assert v.cookie.startswith(f"{COOKIE_PREFIX}8080={TOKEN};") and "HttpOnly" in v.cookie
    assert "SameSite=Strict" in v.cookie
    assert _check(a, "/", Host="127.0.0.1:8080", Cookie=f"{COOKIE_PREFIX}8080={TOKEN}").allowed
    assert _check(a, "/assets/index.js", Host="127.0.0.1:8080", Cookie=f"x=1; {COOKIE_PREFIX}8080={TOKEN}").allowed
    assert not _check(a, "/assets/index.js", Host="127.0.0.1:8080").allowed
    assert not _check(a, "/?token=wrong", Host="127.0.0.1:8080").allowed
    # Another dashboard's cookie (another port) is not this one's.
    assert not _check(a, "/", Host="127.0.0.1:8080", Cookie=f"{COOKIE_PREFIX}8081={TOKEN}").allowed


def test_websocket_needs_its_own_origin_and_the_token():
    a = DashboardAccess("127.0.0.1", TOKEN)
    ws = dict(Host="127.0.0.1:8080", Upgrade="websocket", Cookie=f"{COOKIE_PREFIX}8080={TOKEN}")
    assert _check(a, "/", Origin="http://127.0.0.1:8080", **ws).allowed
    for origin in ("http://evil.example", "http://127.0.0.1:9999", "null", "https://127.0.0.1:8080", None):
        hdr = dict(ws, **({"Origin": origin} if origin is not None else {}))
        v = _check(a, "/", **hdr)
        assert v.status == 403 and "Origin" in v.reason, origin
    no_cookie = {k: v for k, v in ws.items() if k != "Cookie"}
    assert not _check(a, "/", Origin="http://127.0.0.1:8080", **no_cookie).allowed
    assert _check(a, f"/?token={TOKEN}", Origin="http://127.0.0.1:8080", **no_cookie).allowed   # a script client


def test_dns_rebinding_and_foreign_hosts_are_refused():
    a = DashboardAccess("127.0.0.1", None)                          # even without a token
    assert not _check(a, "/", Host="evil.example:8080").allowed
    assert not _check(a, "/", Host="evil.example:8080", Upgrade="websocket", Origin="http://evil.example:8080").allowed
    assert not _check(a, "/").allowed                               # no Host at all
    assert not _check(a, "/", Host="127.0.0.1:notaport").allowed
    assert _check(a, "/", Host="localhost:8080").allowed
    assert _check(a, "/", Host="[::1]:8080", Upgrade="websocket", Origin="http://[::1]:8080").allowed
    assert not _check(a, "/", Host="localhost:8080", Upgrade="websocket", Origin="http://evil.example").allowed
    named = DashboardAccess("groundstation.local", TOKEN)
    assert _check(named, f"/?token={TOKEN}", Host="groundstation.local:8080").status == 303


def test_no_token_is_for_loopback_only():
    for host in ("0.0.0.0", "192.168.1.20", "gcs.example", "::"):
        with pytest.raises(GcsError, match=f"--host {re.escape(host)} without a token"):
            DashboardAccess(host, None)
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        assert DashboardAccess(host, None).token is None
    assert DashboardAccess("0.0.0.0", TOKEN).url(8080) == f"http://127.0.0.1:8080/?token={TOKEN}"
    assert TOKEN not in repr(DashboardAccess("127.0.0.1", TOKEN))


@settings(max_examples=300, deadline=None)
@given(path=st.text(max_size=60), host=st.sampled_from(["127.0.0.1:8080", "localhost:8080", "evil.example", ""]),
       upgrade=st.booleans(), origin=st.one_of(st.none(), st.text(max_size=30)),
       cookie=st.one_of(st.none(), st.text(max_size=60)))
def test_nothing_without_the_token_gets_through(path, host, upgrade, origin, cookie):
    a = DashboardAccess("127.0.0.1", TOKEN)
    headers = {"Host": host}
    if upgrade:
        headers["Upgrade"] = "websocket"
    if origin is not None:
        headers["Origin"] = origin
    if cookie is not None:
        headers["Cookie"] = cookie
    v = a.check(path, headers)
    if TOKEN not in path + (cookie or ""):
        assert v.status == 403
    if v.allowed and upgrade:
        assert origin == f"http://{host}"


# ------------------------------------------------------------------------------------ on a real dashboard


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory, singapore16):
    from gcs.app import GroundStation
    from link.clock import SystemClock
    from link.keys import MasterKey

    show = singapore16
    port = free_port()
    state = {}

    async def main(stop):
        gs = GroundStation(show, MasterKey(1, bytes(32)), SystemClock(), [("127.0.0.1", 0)], http_port=port,
                           access=DashboardAccess("127.0.0.1", TOKEN))
        await gs.start()
        state["gs"] = gs
        await gs.run(stop)

    with serving(main):
        wait(lambda: "gs" in state, "the dashboard")
        yield state["gs"], state["gs"].server.get_port()


def _receive_some(ws, n=3, timeout=10.0) -> int:
    got = 0
    end = time.monotonic() + timeout
    while got < n and time.monotonic() < end:
        try:
            ws.recv(timeout=1.0)
            got += 1
        except TimeoutError:
            pass
    return got


def test_a_websocket_client_with_a_foreign_origin_gets_nothing(dashboard):
    gs, port = dashboard
    url = f"ws://127.0.0.1:{port}/"
    for origin, cookie in (("http://evil.example", TOKEN), (f"http://127.0.0.1:{port}", None),
                           (f"http://127.0.0.1:{port + 1}", TOKEN)):
        headers = {"Cookie": f"{COOKIE_PREFIX}{port}={cookie}"} if cookie else {}
        with pytest.raises(InvalidStatus) as exc:
            connect(url, origin=origin, additional_headers=headers, subprotocols=["viser-v1.1.1"], open_timeout=10)
        assert exc.value.response.status_code == 403
    assert gs.access.refused >= 3
    assert not gs.server.get_clients()                              # no client was ever created
    # The dashboard's own page, with the token: the viser messages flow.
    import viser

    with connect(url, origin=f"http://127.0.0.1:{port}", additional_headers={"Cookie": f"{COOKIE_PREFIX}{port}={TOKEN}"},
                 subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10) as ws:
        assert _receive_some(ws) >= 1


def test_every_command_asks_the_clients_own_handshake(dashboard):
    """The panels' `may_command(client)` re-checks the handshake of that client's own connection."""
    from types import SimpleNamespace

    import viser

    gs, port = dashboard
    assert gs.may_command == gs.access.may_command and gs.h_commands.allowed == gs.access.may_command
    with connect(f"ws://127.0.0.1:{port}/", origin=f"http://127.0.0.1:{port}",
                 additional_headers={"Cookie": f"{COOKIE_PREFIX}{port}={TOKEN}"},
                 subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10) as ws:
        assert _receive_some(ws) >= 1
        # viser lists a client once its page reports a camera; the handle needs only its id and server.
        infra = gs.server._websock_server
        (cid,) = infra._live_connections
        client = SimpleNamespace(client_id=cid, _viser_server=gs.server)
        assert gs.access.may_command(client)
        # The same client seen through a connection without the token, or without its own Origin: refused.
        real = infra._live_connections[client.client_id]
        for headers in ({"Host": f"127.0.0.1:{port}", "Origin": f"http://127.0.0.1:{port}", "Upgrade": "websocket"},
                        {"Host": f"127.0.0.1:{port}", "Origin": "http://evil.example", "Upgrade": "websocket",
                         "Cookie": f"{COOKIE_PREFIX}{port}={TOKEN}"}):
            fake = SimpleNamespace(request=SimpleNamespace(path="/", headers=headers))
            infra._live_connections[client.client_id] = fake
            try:
                assert not gs.access.may_command(client)
            finally:
                infra._live_connections[client.client_id] = real
        assert gs.access.may_command(client)
    # A closed client, or anything that is not a viser client, may not command.
    wait(lambda: not infra._live_connections, "the connection gone")
    assert not gs.access.may_command(client)
    assert not gs.access.may_command(object())


def test_the_page_itself_is_refused_without_the_token(dashboard):
    gs, port = dashboard
    with pytest.raises(urllib.error.HTTPError) as exc:
        urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10)
    assert exc.value.code == 403 and b"needs its token" in exc.value.read()
    opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
    with opener.open(gs.url, timeout=10) as page:                   # the printed URL: redirect, cookie, page
        assert page.status == 200 and b"<html" in page.read().lower()
        assert page.geturl() == f"http://127.0.0.1:{port}/"


def test_refusals_reach_the_event_log(dashboard):
    gs, port = dashboard
    wait(lambda: any("dashboard refused" in e.text for e in gs.registry.events), "the refusal event", 15)


def test_nightshow_gcs_refuses_a_foreign_origin_and_serves_its_token(tmp_path):
    from choreography.cli import main
    from link.keys import init_master

    nshow = tmp_path / "s.nshow"
    assert main(["compile", str(ROOT / "shows" / "singapore16.toml"), "-o", str(nshow)]) == 0
    init_master(tmp_path / "keys")
    port, link = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "choreography.cli", "gcs", "--show", str(nshow), "--keys",
                             str(tmp_path / "keys"), "--port", str(port), "--link", f"127.0.0.1:{link}",
                             "--log", str(tmp_path / "events.log")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = proc.stdout.readline()
        m = re.match(r"dashboard on (http://127\.0\.0\.1:(\d+)/\?token=(\S+))$", line.strip())
        assert m, line + (proc.stderr.read() if proc.poll() is not None else "")
        url, port, token = m.group(1), int(m.group(2)), m.group(3)
        with pytest.raises(InvalidStatus) as exc:
            connect(f"ws://127.0.0.1:{port}/?token={token}", origin="http://evil.example", open_timeout=10)
        assert exc.value.response.status_code == 403
        import viser

        with connect(f"ws://127.0.0.1:{port}/?token={token}", origin=f"http://127.0.0.1:{port}",
                     subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10) as ws:
            assert _receive_some(ws) >= 1
        # A second ground station on the same keys is refused: the master key is locked.
        res = subprocess.run([sys.executable, "-m", "choreography.cli", "gcs", "--show", str(nshow), "--keys",
                              str(tmp_path / "keys"), "--port", str(free_port()), "--link", f"127.0.0.1:{free_port()}"],
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert res.returncode == 2 and "in use by another running process" in res.stderr
        assert "Traceback" not in res.stderr
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_a_non_loopback_host_without_a_token_is_refused_at_start(tmp_path):
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "gcs", "--show", "none.nshow", "--keys", "k",
                          "--host", "0.0.0.0", "--no-token"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 2 and "without a token" in res.stderr and "Traceback" not in res.stderr
