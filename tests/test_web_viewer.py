"""`run_all.sh --web` in a real browser: Debian's headless Chromium, driven by Playwright, opens
the live web viewer during a game and must be showing the recording's designed layout (the
named views of services.common.recording.default_blueprint), not Rerun's automatic grid.

The web viewer is a canvas; what it shows is read from the viewer itself: the page's viewer
handle (`window._handle`, set by Rerun's index.html) encodes its active blueprint as RRD bytes
(`save_blueprint()`), and the views named in it are compared with the layout's. The browser
opens after the sim has logged (a late viewer): the sink replays its stream, data before the
conductor's blueprint, which is what used to leave the viewer on its automatic layout.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import time
import urllib.parse
from pathlib import Path

import pytest

from tests.conftest import ROOT, free_port
from tests.test_recording import _read_until, blueprint_view_names, layout_view_names

playwright_api = pytest.importorskip("playwright.sync_api", reason="deploy/setup.sh installs it")
CHROMIUM = shutil.which("chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
"""Offline: Playwright's own browser download is not reachable, nor is anything else."""
WATCH_RE = re.compile(r"watch live at (http://127\.0\.0\.1:\d+/\?url=\S+)")
SAVE_BLUEPRINT_JS = ("() => { try { return Array.from(window._handle.save_blueprint()); } "
                     "catch (e) { return null; } }")
"""The viewer's active blueprint as RRD bytes (null before the viewer has started)."""


def wait_port(url: str, timeout_s: float) -> None:
    port = int(urllib.parse.urlsplit(url).port or 0)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise AssertionError(f"nothing listens on {port} after {timeout_s:.0f} s")


@pytest.mark.timeout(900)
@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (deploy/setup.sh installs it)")
def test_the_live_web_viewer_shows_the_recordings_layout(tmp_path: Path) -> None:
    out = tmp_path / "game"
    web_port = free_port()
    game = subprocess.Popen(["bash", "deploy/run_all.sh", "--bus", f"tcp/127.0.0.1:{free_port()}",
                             "--out", str(out), "--movetime", "0.05", "--realtime", "1",
                             "--max-plies", "8", "--web", str(web_port)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    seen: list[str] = []
    want = sorted(layout_view_names(tmp_path))
    shown: list[str] = []
    try:
        url = _read_until(game, WATCH_RE, 300, seen).group(1)
        wait_port(url, 120)
        with playwright_api.sync_playwright() as pw:
            browser = pw.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=CHROMIUM,
                args=CHROMIUM_ARGS, viewport={"width": 1400, "height": 900})
            try:
                page = browser.new_page()
                page.goto(url)
                deadline = time.monotonic() + 240
                while time.monotonic() < deadline:  # bounded: until the layout is in use
                    data = page.evaluate(SAVE_BLUEPRINT_JS)
                    if data:
                        active = tmp_path / "active.rbl"
                        active.write_bytes(bytes(data))
                        shown = sorted(blueprint_view_names(active))
                        if shown == want:
                            break
                    time.sleep(2.0)
                time.sleep(5.0)  # let the views draw what has arrived, for the picture
                page.screenshot(path=str(tmp_path / "web_viewer.png"))
            finally:
                browser.close()
        print(f"screenshot: {tmp_path / 'web_viewer.png'}")
    finally:
        if game.poll() is None:
            os.killpg(game.pid, signal.SIGTERM)
        output, _ = game.communicate(timeout=120)
    assert shown == want, (shown, "".join(seen)[-3000:] + output[-3000:])
