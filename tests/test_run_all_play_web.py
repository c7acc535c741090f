"""`deploy/run_all.sh --white human --play-web PORT`: the orchestrator starts the player's page
with the game, prints its URL, and the page's moves reach the game (through a real socket)."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
from pathlib import Path
from typing import Any

import aiohttp

from tests.conftest import ROOT, free_port

FIFTY_MOVES = "4k3/8/8/8/8/8/3R4/4K3 w - - 100 80"


async def claim_draw(url: str, port: int) -> list[dict[str, Any]]:
    """Open the printed page's socket, take the move, claim the draw; every message seen."""
    token = url.split("token=")[1]
    seen: list[dict[str, Any]] = []
    async with (
        aiohttp.ClientSession() as http,
        http.ws_connect(
            f"http://127.0.0.1:{port}/ws", headers={"Origin": f"http://127.0.0.1:{port}"}
        ) as ws,
    ):
        await ws.send_str(json.dumps({"type": "hello", "token": token}))
        claimed = False
        while True:
            msg = await ws.receive(timeout=180)
            if msg.type != aiohttp.WSMsgType.TEXT:
                break
            data = json.loads(msg.data)
            seen.append(data)
            view = data.get("view", {})
            if view.get("activity") == "waiting_for_you" and not claimed:
                claimed = True
                await ws.send_str(
                    json.dumps(
                        {
                            "type": "action",
                            "action": "draw_claim",
                            "token": token,
                            "game_id": view["game_id"],
                            "ply": view["ply"],
                        }
                    )
                )
            if view.get("activity") == "over":
                break
    return seen


def test_run_all_serves_the_page_and_prints_its_url(tmp_path: Path) -> None:
    port, web, bus = free_port(), free_port(), f"tcp/127.0.0.1:{free_port()}"
    run = subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            bus,
            "--out",
            str(tmp_path / "game"),
            "--white",
            "human",
            "--start-fen",
            FIFTY_MOVES,
            "--play-web",
            str(port),
            "--web",
            str(web),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    try:
        assert run.stderr is not None
        url = None
        for line in run.stderr:
            found = re.search(r"run_all: play at (http://127\.0\.0\.1:\d+/\?token=\S+)", line)
            if found:
                url = found.group(1)
                break
        assert url is not None and url.startswith(f"http://127.0.0.1:{port}/?token=")
        seen = asyncio.run(claim_draw(url, port))
        _, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.terminate()  # the orchestrator stops every service it started
            run.wait(timeout=120)
    assert run.returncode == 0, err
    hello = next(m for m in seen if m["type"] == "hello")
    assert hello["rerun_url"].startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp")
    assert any(m["type"] == "accepted" for m in seen)
    report = json.loads((tmp_path / "game" / "report.json").read_text())
    assert (report["result"], report["termination"]) == ("1/2-1/2", "fifty_moves")
    logs = tmp_path / "game" / "logs"
    assert (logs / "webplay.log").is_file()
    spec = json.loads((logs / "supervisor.json").read_text())
    [webplay] = [s for s in spec["services"] if s["name"] == "webplay"]
    assert url.split("token=")[1] not in " ".join(webplay["argv"])  # not on a command line
