"""Headless Chromium for the live-view tests, through Playwright driving the system browser.

Playwright's Python package carries its own driver; given ``executable_path`` it launches the
Debian ``chromium`` and never downloads a browser. Without that browser the tests skip and say
what to install, except in CI (``CI=true``), where a missing browser is a failure: .ci/run
installs it.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_path() -> str:
    """The system Chromium, or skip (fail in CI) with what to install."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    message = "the live-view tests need Chromium: apt-get install -y chromium (Debian package)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message + " — .ci/run should have installed it", pytrace=False)
    pytest.skip(message)


@contextmanager
def browser_page(profile: Path, width: int = 1280, height: int = 800) -> Iterator[Any]:
    """A page in a fresh headless Chromium profile; console errors fail the test at the end."""
    executable = chromium_path()
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
    errors: list[str] = []
    with sync_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=executable,
            headless=True,
            args=CHROMIUM_FLAGS,
            viewport={"width": width, "height": height},
        )
        try:
            page = context.new_page()
            page.on("pageerror", lambda exc: errors.append(f"page error: {exc}"))
            page.on(
                "console",
                lambda m: (
                    errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None
                ),
            )
            yield page
        finally:
            context.close()
    assert not errors, errors


def wait_js(page: Any, expression: str, timeout: float, what: str) -> Any:
    """Poll a JavaScript expression on the page until it is truthy; its value. On a timeout
    the message carries what the page knew of the robot (status, last commands sent)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = page.evaluate(expression)
        if value:
            return value
        time.sleep(0.1)
    known = page.evaluate(
        "JSON.stringify({status: tb3view.robots.tb3 && tb3view.robots.tb3.status,"
        " sent: tb3view.sent.slice(-3), refused: tb3view.refused.slice(-3)})"
    )
    raise AssertionError(f"page never showed {what} ({expression}) in {timeout} s; page: {known}")
