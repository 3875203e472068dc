"""Browser-test fixtures: Debian's headless Chromium driven by Playwright (no browser download).

The browser runs with SwiftShader (software WebGL), so the three.js viewer draws without a GPU.
Screenshots go to test-artifacts/browser/ (git-ignored).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "test-artifacts" / "browser"
CHROMIUM = os.environ.get("PLANA3R_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--use-angle=swiftshader",  # software WebGL: no GPU on CI
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--no-sandbox",  # CI runs as root
]


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        pytest.fail(f"{CHROMIUM} missing: run scripts/install-system-deps.sh (installs Debian's chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


class PageLog:
    """Console errors and failed page scripts, asserted empty by the tests."""

    def __init__(self) -> None:
        self.errors: list[str] = []

    def on_console(self, msg: object) -> None:
        if msg.type == "error":  # type: ignore[attr-defined]
            self.errors.append(f"console: {msg.text}")  # type: ignore[attr-defined]

    def on_pageerror(self, exc: object) -> None:
        self.errors.append(f"pageerror: {exc}")

    def unexpected(self, allowed: tuple[str, ...] = ()) -> list[str]:
        return [e for e in self.errors if not any(a in e for a in allowed)]


@pytest.fixture
def page(browser: object) -> Iterator[object]:
    context = browser.new_context(viewport={"width": 1280, "height": 1000})  # type: ignore[attr-defined]
    pg = context.new_page()
    log = PageLog()
    pg.on("console", log.on_console)
    pg.on("pageerror", log.on_pageerror)
    pg.log = log  # type: ignore[attr-defined]
    pg.set_default_timeout(30_000)
    yield pg
    context.close()


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
