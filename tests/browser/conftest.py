"""Headless Chromium for browser tests: the system binary, launched the way this machine allows."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium for one test module (Playwright's sync API runs an event loop while it is
    open, so it must be closed before other modules use asyncio.run)."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make test` installs it (apt-get install chromium)")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


def free_port() -> int:
    """A loopback TCP port nobody listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(cond, what: str, timeout: float = 30.0) -> None:
    """Poll `cond` until true; fail naming `what` after `timeout` s."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@contextmanager
def serving(main):
    """Run `main(stop)`, a coroutine function, on an event loop in a background thread for the block.

    `stop` is an asyncio.Event set when the block ends; `main` returns once its servers have stopped.
    """
    done = threading.Event()

    def run():
        async def outer():
            stop = asyncio.Event()
            task = asyncio.create_task(main(stop))
            while not done.is_set() and not task.done():
                await asyncio.sleep(0.05)
            stop.set()
            await task

        asyncio.run(outer())

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield
    finally:
        done.set()
        th.join(timeout=30)
