"""Every service refuses a bad --cell-file before it starts: exit 2, one line naming the key;
the inbound gateway's `i` image follows the cell's camera."""

from __future__ import annotations

import base64
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from schemas.messages import Image
from services.common.cell import PAPER_CELL, CameraSpec
from services.gateway.inbound import image_bytes
from services.gateway.protocol import udp_image_bytes
from tests.conftest import ROOT

SERVICES = [
    ["services.sim"],
    ["services.planner"],
    ["services.vision"],
    ["services.gateway", "inbound"],
    ["services.gateway", "hardware"],
    ["services.conductor", "--check"],
]


@pytest.mark.parametrize("argv", SERVICES, ids=[" ".join(a) for a in SERVICES])
def test_a_bad_cell_file_stops_every_service_with_one_line(argv: list[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[board]\nsquare_mm = 52\n")
    out = subprocess.run(
        [sys.executable, "-m", *argv, "--bus", "tcp/127.0.0.1:9", "--cell-file", str(bad)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown key board.square_mm" in lines[0], out.stderr


def _image(width: int, height: int, rgb: bool) -> tuple[Image, np.ndarray]:
    shape = (height, width, 3) if rgb else (height, width)
    pixels = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    return Image(
        width_px=width,
        height_px=height,
        encoding="rgb8" if rgb else "mono8",
        stamp_s=0.0,
        data_b64=base64.b64encode(pixels.tobytes()).decode(),
    ), pixels


def test_the_udp_image_is_what_the_cells_camera_sees() -> None:
    image, pixels = _image(250, 250, False)
    assert image_bytes(image) == pixels.tobytes()
    assert udp_image_bytes(PAPER_CELL.camera) == 62_500
    small_rgb = CameraSpec(width_px=120, height_px=90, color="rgb")
    image, pixels = _image(120, 90, True)
    assert image_bytes(image, small_rgb) == pixels.tobytes()
    assert udp_image_bytes(small_rgb) == 120 * 90 * 3
    with pytest.raises(ValueError, match="the cell's UDP image is 120x90"):
        image_bytes(_image(250, 250, False)[0], small_rgb)
    with pytest.raises(ValueError, match="more than one UDP datagram"):
        udp_image_bytes(CameraSpec(width_px=640, height_px=480, color="rgb"))


def test_the_hardware_link_takes_an_image_of_the_cells_size() -> None:
    """A 200x150 gray camera: the link takes a 30,000-byte reply to `i` as the image; one of
    the paper's 62,500 bytes is no reply it knows."""
    from services.gateway.reliability import Link, LinkTimeout

    sent: list[bytes] = []
    replies: list[bytes] = []

    def send(datagram: bytes) -> None:
        sent.append(datagram)
        seq = datagram.split(b"#")[0]
        replies.append(seq + b"#" + pixels)

    def receive(_timeout: float) -> bytes | None:
        return replies.pop(0) if replies else None

    clock = iter(range(10_000)).__next__
    camera = CameraSpec(width_px=200, height_px=150)
    pixels = bytes(200 * 150)
    link = Link(
        send,
        receive,
        lambda: float(clock()) * 0.01,
        first_seq=1,
        image_bytes=udp_image_bytes(camera),
    )
    reply = link.exchange("i", deadline_s=1.0)
    assert (reply.kind, len(reply.body)) == ("image", 30_000)
    pixels = bytes(250 * 250)
    with pytest.raises(LinkTimeout, match="unusable reply"):
        link.exchange("i", deadline_s=0.5)


def test_a_game_resumes_only_in_a_cell_of_its_geometry(tmp_path: Path) -> None:
    from schemas.messages import GameOptions
    from services.conductor import persistence
    from services.conductor.game import Game

    tournament = ROOT / "deploy" / "cells" / "tournament.toml"
    game = Game.new(options=GameOptions(cell="tournament", cell_file=str(tournament)))
    persistence.save_state(tmp_path, game)

    def check(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [
                sys.executable,
                "-m",
                "services.conductor",
                "--check",
                "--resume",
                str(tmp_path),
                *extra,
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )

    refused = check()
    assert refused.returncode == 2
    assert "was played in the cell" in refused.stderr and str(tournament) in refused.stderr
    assert check("--cell-file", str(tournament)).returncode == 0
