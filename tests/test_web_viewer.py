"""`--web` in a real browser: Debian's headless Chromium, driven by Playwright, opens Rerun's live
web viewer on the run's sink and must be showing the recording's designed layout (the named
views of services.common.recording.default_blueprint), not Rerun's automatic grid.

The web viewer is a canvas; what it shows is read from the viewer itself: the page's viewer
handle (`window._handle`, set by Rerun's index.html) encodes its active blueprint as RRD bytes
(`save_blueprint()`), and the views named in it are compared with the layout's.

Two orders: a viewer that already shows data (on its automatic layout) when the conductor's
layout arrives, as a browser opened at the start of a run does (the real sink, web server and
layout call, the data from a stand-in for the sim, so the order is certain); and a viewer
opened during a real game (`run_all.sh --web`), which gets the sink's whole stream replayed.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from services.common import recording
from tests.conftest import ROOT, free_port, stop_all
from tests.test_recording import _read_until, blueprint_view_names, layout_view_names

playwright_api = pytest.importorskip("playwright.sync_api", reason="deploy/setup.sh installs it")
if TYPE_CHECKING:
    from playwright.sync_api import BrowserContext, Playwright
    from playwright.sync_api import Page as PlaywrightPage
CHROMIUM = shutil.which("chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
"""Offline: Playwright's own browser download is not reachable, nor is anything else."""
WATCH_RE = re.compile(r"watch live at (http://127\.0\.0\.1:\d+/\?url=\S+)")
SAVE_BLUEPRINT_JS = (
    "() => { try { return Array.from(window._handle.save_blueprint()); } "
    "catch (e) { return null; } }"
)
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


def active_view_names(page: PlaywrightPage, tmp: Path) -> list[str] | None:
    """The named views of the viewer's active blueprint (None before it has one)."""
    data = page.evaluate(SAVE_BLUEPRINT_JS)
    if not data:
        return None
    active = tmp / "active.rbl"
    active.write_bytes(bytes(data))
    return sorted(blueprint_view_names(active))


def wait_view_names(
    page: PlaywrightPage, tmp: Path, want: list[str] | None, timeout_s: float
) -> list[str] | None:
    """Poll (bounded) until the active blueprint's named views are `want` (None: until there
    is an active blueprint at all); returns the last seen."""
    deadline = time.monotonic() + timeout_s
    shown = None
    while time.monotonic() < deadline:
        shown = active_view_names(page, tmp)
        if shown is not None and (want is None or shown == want):
            break
        time.sleep(1.0)
    return shown


def open_browser(pw: Playwright, tmp: Path) -> BrowserContext:
    """Headless Chromium with a fresh profile, offline."""
    return pw.chromium.launch_persistent_context(
        str(tmp / "chromium-profile"),
        executable_path=CHROMIUM,
        args=CHROMIUM_ARGS,
        viewport={"width": 1400, "height": 900},
    )


def python(code: str, env: dict[str, str]) -> None:
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr


SIM_STAND_IN = """
import rerun as rr
from services.common import recording
recording.init_recording("sim")
for i in range(50):
    recording.set_sim_time(0.1 * i)
    recording.log("scene/arm/w/magnet", rr.Points3D([[0.1, 0.1, 0.1 + 0.001 * i]]))
    recording.log("motion/w/tip_speed/executed", rr.Scalars(0.01 * i))
    recording.log("log/sim", rr.TextLog(f"step {i}"))
recording.close_recording()
"""
CONDUCTOR_LAYOUT = """
from services.common import recording
recording.init_recording("conductor", blueprint=True)
recording.close_recording()
"""


@pytest.mark.timeout(600)
@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (deploy/setup.sh installs it)")
def test_a_viewer_showing_data_switches_to_the_layout_when_it_arrives(tmp_path: Path) -> None:
    sink_port, web_port = free_port(), free_port()
    env = {
        **os.environ,
        recording.RERUN_URL_ENV: recording.sink_url(sink_port),
        recording.RECORDING_ID_ENV: "web-viewer-test",
        "RERUN_ANALYTICS": "0",
    }
    recorder = [sys.executable, "-m", "services.recorder"]
    procs = [
        subprocess.Popen(
            [
                *recorder,
                "sink",
                "--port",
                str(sink_port),
                "--save",
                str(tmp_path / "recording.rrd"),
            ],
            cwd=ROOT,
            env=env,
        )
    ]
    want = sorted(layout_view_names(tmp_path))
    try:
        procs.append(
            subprocess.Popen(
                [*recorder, "web", "--port", str(web_port), "--sink", str(sink_port)],
                cwd=ROOT,
                env=env,
            )
        )
        url = f"http://127.0.0.1:{web_port}/?url=" + urllib.parse.quote(
            recording.sink_url(sink_port), safe=""
        )
        wait_port(recording.sink_url(sink_port).replace("rerun+", ""), 60)
        wait_port(url, 60)
        python(SIM_STAND_IN, env)
        with playwright_api.sync_playwright() as pw:
            browser = open_browser(pw, tmp_path)
            try:
                page = browser.new_page()
                page.goto(url)
                before = wait_view_names(page, tmp_path, None, 180)
                assert before == [], before  # data, no layout yet: the automatic one
                python(CONDUCTOR_LAYOUT, env)
                shown = wait_view_names(page, tmp_path, want, 120)
            finally:
                browser.close()
    finally:
        stop_all(procs)
    assert shown == want


@pytest.mark.timeout(900)
@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (deploy/setup.sh installs it)")
def test_the_live_web_viewer_shows_the_recordings_layout_during_a_game(tmp_path: Path) -> None:
    out = tmp_path / "game"
    web_port = free_port()
    game = subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            str(out),
            "--movetime",
            "0.05",
            "--realtime",
            "1",
            "--max-plies",
            "8",
            "--web",
            str(web_port),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    seen: list[str] = []
    want = sorted(layout_view_names(tmp_path))
    shown: list[str] | None = None
    try:
        url = _read_until(game, WATCH_RE, 300, seen).group(1)
        wait_port(url, 120)
        with playwright_api.sync_playwright() as pw:
            browser = open_browser(pw, tmp_path)
            try:
                page = browser.new_page()
                page.goto(url)
                shown = wait_view_names(page, tmp_path, want, 240)
                time.sleep(10.0)  # let the views draw what has arrived, for the picture
                page.screenshot(path=str(tmp_path / "web_viewer.png"))
            finally:
                browser.close()
        print(f"screenshot: {tmp_path / 'web_viewer.png'}")
    finally:
        if game.poll() is None:
            os.killpg(game.pid, signal.SIGTERM)
        output, _ = game.communicate(timeout=120)
    assert shown == want, (shown, "".join(seen)[-3000:] + output[-3000:])
