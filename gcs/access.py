"""Who may use the dashboard: its own page, in a browser that was given this run's token.

A web UI on 127.0.0.1 is reachable from every web page the operator's
browser opens (a hostile page can open `ws://127.0.0.1:8080` and click
"land all") and, with `--host`, from the whole network. The dashboard is
gated the way Jupyter gates a notebook server:

- **Per-run token.** A random token is made at start and printed with the
  URL (`http://127.0.0.1:8080/?token=...`). Every HTTP request and every
  WebSocket handshake must carry it: in the query string, or in the
  `HttpOnly`, `SameSite=Strict` cookie the first request with the token
  sets (it then redirects to the bare URL, so the token leaves the address
  bar and the history). Without it nothing is served, so no command control
  is shown, and no command can be sent (every command goes over the
  WebSocket).
- **Origin.** A WebSocket handshake must come from the dashboard's own page:
  its `Origin` must be `http://` + its `Host` (browsers set both; a foreign
  page cannot forge them), and the `Host` must name this machine by an IP
  address, `localhost` or the `--host` name given (a DNS-rebinding page has
  its own name there).
- `--host` other than loopback without a token is refused at start.

The interface is narrow on purpose: `DashboardAccess.serve(...)` returns the
`viser.ViserServer` to build panels on, and every client of it has passed
both checks; `may_command(client)` re-checks a client's own handshake, for
the panels to ask on every command. `check(path, headers)` is
the whole decision, a pure function, for tests. The preview (no commands)
does not use this and stays open.

viser 1.1 has no hook for its HTTP handshake: `serve` wraps the
`process_request` viser gives `websockets.asyncio.server.serve`, by
replacing that function only while `ViserServer.__init__` runs (viser calls
it, in its server thread, before the constructor returns), and refuses to
serve at all if the wrapper was not used (a viser that starts differently).
"""

from __future__ import annotations

import contextlib
import hmac
import http
import io
import ipaddress
import secrets
import threading
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

from .errors import GcsError

TOKEN_PARAM = "token"
COOKIE_PREFIX = "nightshow-token-"
_HOOK_LOCK = threading.Lock()


def is_loopback(host: str) -> bool:
    """Whether `host` is a loopback address or `localhost`."""
    if host.strip("[]").lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    """A fresh random token (24 bytes, URL-safe base64)."""
    return secrets.token_urlsafe(24)


@dataclass(frozen=True)
class Verdict:
    """What to do with one HTTP request or WebSocket handshake."""

    status: int
    """200 to let it through, 303 to redirect (setting the cookie), 403 to refuse."""
    reason: str = ""
    """Why it was refused (the response body)."""
    location: str | None = None
    cookie: str | None = None
    """A Set-Cookie value."""

    @property
    def allowed(self) -> bool:
        """Whether the request goes on to the dashboard."""
        return self.status == 200


class DashboardAccess:
    """The dashboard's gate: its token, and the checks of every request.

    Args:
        host: the address the dashboard binds.
        token: this run's token; None runs without one (loopback only).

    Raises:
        GcsError: a non-loopback `host` without a token.
    """

    def __init__(self, host: str = "127.0.0.1", token: str | None = None):
        if token is None and not is_loopback(host):
            raise GcsError(f"--host {host} without a token would let anyone who reaches it command the fleet; "
                           "drop --no-token (the token is printed with the URL)")
        self.host = host
        self.token = token
        self.refused = 0
        """Requests refused so far (any thread)."""
        self.last_refusal: str | None = None

    def __repr__(self) -> str:
        return f"DashboardAccess(host={self.host!r}, token={'<hidden>' if self.token else None})"

    def url(self, port: int, host: str | None = None) -> str:
        """The address to open: with the token, as Jupyter prints it."""
        host = host or self.host
        if host in ("0.0.0.0", "::", ""):
            host = "127.0.0.1"
        shown = f"[{host}]" if ":" in host and not host.startswith("[") else host
        return f"http://{shown}:{port}/" + (f"?{TOKEN_PARAM}={self.token}" if self.token else "")

    def _host_allowed(self, hostname: str) -> bool:
        name = hostname.strip("[]").lower()
        if name == "localhost" or name == self.host.strip("[]").lower():
            return True
        try:
            ipaddress.ip_address(name)
            return True
        except ValueError:
            return False

    def check(self, path: str, headers) -> Verdict:
        """Decide one request.

        Args:
            path: the request target (path and query string).
            headers: its headers (a mapping with `get`; names case-insensitive as in HTTP).

        Returns:
            The verdict.
        """
        host_header = headers.get("Host") or ""
        try:
            where = urlsplit(f"//{host_header}")
            hostname, port = where.hostname or "", where.port or 80
        except ValueError:
            hostname, port = "", 0
        if not hostname or not self._host_allowed(hostname):
            return self._refuse(f"Host {host_header!r} is not this dashboard's name")
        if (headers.get("Upgrade") or "").lower() == "websocket":
            origin = headers.get("Origin")
            if origin != f"http://{host_header}":
                return self._refuse(f"a WebSocket from Origin {origin!r}, not from the dashboard's own page")
        if self.token is None:
            return Verdict(200)
        parts = urlsplit(path)
        offered = parse_qs(parts.query).get(TOKEN_PARAM, [])
        name = f"{COOKIE_PREFIX}{port}"
        if any(hmac.compare_digest(t.encode(), self.token.encode()) for t in offered):
            if (headers.get("Upgrade") or "").lower() == "websocket":
                return Verdict(200)
            return Verdict(303, location=parts.path or "/",
                           cookie=f"{name}={self.token}; HttpOnly; SameSite=Strict; Path=/")
        if hmac.compare_digest(_cookie(headers, name).encode(), self.token.encode()):
            return Verdict(200)
        return self._refuse("this dashboard needs its token: open the URL `nightshow gcs` printed "
                            "(http://HOST:PORT/?token=...)")

    def may_command(self, client) -> bool:
        """Whether a dashboard client may command: its own WebSocket handshake passes `check` again.

        The panels ask this on every command (`GroundStation(may_command=...)`). A client whose
        connection cannot be found (closed, or a viser that keeps its connections elsewhere) may not.

        Args:
            client: a `viser.ClientHandle`.
        """
        try:
            connection = client._viser_server._websock_server._live_connections[client.client_id]
            request = connection.request
        except (AttributeError, KeyError):
            return False
        return request is not None and self.check(request.path, request.headers).allowed

    def _refuse(self, reason: str) -> Verdict:
        self.refused += 1
        self.last_refusal = reason
        return Verdict(403, reason)

    def serve(self, port: int, **viser_kwargs):
        """Start a viser server on (`host`, `port`) whose every request passes `check`.

        Args:
            port: the port (viser moves to the next free one if it is taken: see `get_port()`).
            viser_kwargs: passed to `viser.ViserServer`.

        Returns:
            The running `viser.ViserServer`.

        Raises:
            RuntimeError: the gate could not be installed (then nothing is served).
        """
        import viser
        import websockets.asyncio.server as ws_server

        original = ws_server.serve
        installed: list[bool] = []

        def gated(handler, *args, process_request=None, **kwargs):
            installed.append(True)
            return original(handler, *args, process_request=self._wrap(process_request), **kwargs)

        # viser prints its own banner with the bare URL, which without the token only gets the refusal
        # page: the caller prints `url()` instead.
        with _HOOK_LOCK, contextlib.redirect_stdout(io.StringIO()):
            ws_server.serve = gated
            try:
                server = viser.ViserServer(host=self.host, port=port, **viser_kwargs)
            finally:
                ws_server.serve = original
        if not installed:
            server.stop()
            raise RuntimeError("viser started its server another way: the dashboard's access check is not in "
                               "place, so it is not served")
        return server

    def _wrap(self, inner):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        def process_request(connection, request):
            verdict = self.check(request.path, request.headers)
            if verdict.status == 403:
                return connection.respond(http.HTTPStatus.FORBIDDEN, verdict.reason + "\n")
            if verdict.status == 303:
                return Response(303, "See Other", Headers([("Location", verdict.location), ("Set-Cookie", verdict.cookie),
                                                           ("Content-Length", "0"), ("Cache-Control", "no-store")]), b"")
            return inner(connection, request) if inner is not None else None

        return process_request


def _cookie(headers, name: str) -> str:
    """The value of cookie `name` in the request's Cookie headers ('' when absent or malformed)."""
    get_all = getattr(headers, "get_all", None)
    values = get_all("Cookie") if get_all is not None else [headers.get("Cookie") or ""]
    for value in values:
        jar = SimpleCookie()
        try:
            jar.load(value)
        except CookieError:
            continue
        if name in jar:
            return jar[name].value
    return ""
