"""The learned vision as the vision service (`python -m services.vision --pipeline learned`)
on a real bus: it answers the classic pipeline's messages, learns the board from the first
image of a known position they carry, and reads a whole game of real processes."""

from __future__ import annotations

import base64
import json
import random
import subprocess
import sys
from pathlib import Path

import chess
import chess.pgn
import numpy as np
import pytest

from schemas.keys import Routes, build
from schemas.messages import (
    CalibrateReply,
    DetectMoveReply,
    DetectMoveRequest,
    Image,
    ReadBoardReply,
    ReadBoardRequest,
)
from services.common.bus import BusError, BusOptions, client_session, request
from services.common.cell import PAPER_CELL, load_cell
from services.sim.world import SimConfig, World
from services.vision.learned import PositionMismatch
from services.vision.learned_core import LearnedCore, intrinsics_for_cell
from tests.conftest import ROOT, ServiceStarter
from tests.vision_cellfiles import SHIPPED, STAUNTON, random_cells, write_cell_file
from tests.vision_cells import OVERHEAD, CellWorld
from tests.vision_scenes import Scene

PGN = ROOT / "tests" / "data" / "special_moves.pgn"


def _conduct(
    start_service: ServiceStarter,
    bus_endpoint: str,
    out: Path,
    cell: tuple[str, ...],
    *args: str,
    stdin: str | None = None,
) -> dict:  # type: ignore[type-arg]
    """Every real process on `cell` (the learned vision), then the conductor with `args`;
    its report (a conductor that fails fails the test, with what it printed)."""
    for name in ("sim", "planner"):
        start_service(name, *cell)
    start_service("vision", "--pipeline", "learned", *cell)
    start_service("solver")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.conductor",
            "--bus",
            bus_endpoint,
            *args,
            "--out",
            str(out),
            *cell,
        ],
        cwd=ROOT,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    report: dict = json.loads((out / "report.json").read_text())  # type: ignore[type-arg]
    return report


def _play(start_service: ServiceStarter, bus_endpoint: str, out: Path, *cell: str) -> dict:  # type: ignore[type-arg]
    """The special-moves PGN played on `cell`."""
    return _conduct(start_service, bus_endpoint, out, cell, "--pgn-in", str(PGN))


RANDOM_SEED = 90417
RANDOM = random_cells(8, RANDOM_SEED, tuple(load_cell(p) for p in SHIPPED))
"""Eight variations, about the paper and the tournament cell in turn (the first a dark board
in a dark frame, the second a single low lamp, the rest drawn). Five of them play the game
to its end (0, 1, 3, 6 and 7, below); the other three do not yet (docs/VISION.md): 5 stops at
ply 2's board check (a lamp 0.43 m up: h7, the square the pawn left, lies in a neighbour's
shadow and reads as a piece), 2 (gray, a lamp) and 4 (a lamp 0.32 m up) at a re-centring's
check. Before the check knew the last known image, 0 and 3 did."""


@pytest.mark.parametrize(
    "index",
    [None, -1, 0, 1, 3, 6, 7],
    ids=["tournament", "staunton", "random0", "random1", "random3", "random6", "random7"],
)
def test_the_special_moves_game_is_played_to_its_end_on_cells_vision_was_not_shown(
    index: int | None, start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    """Every real process, the learned vision told only the intrinsics: the shipped oblique
    RGB cell, the paper cell with the Staunton look (boxwood and ebony in gray, a key light's
    soft shadows) and five seeded random cells (a dark frame about the paper cell, a low lamp
    beside the a-file, the others with their colours, texture, light and camera pose drawn)
    play the special-moves PGN to its last move. A ply vision refuses is settled by the board
    check; the game never stops on a board that is right."""
    path = SHIPPED[1] if index is None else STAUNTON
    if index is not None and index >= 0:
        variation = RANDOM[index]
        base = SHIPPED[index % 2]
        path = write_cell_file(variation, base, tmp_path / f"{variation.name}.toml")
    report = _play(start_service, bus_endpoint, tmp_path / "game", "--cell-file", str(path))
    game = chess.pgn.read_game(PGN.open())
    assert game is not None
    assert [p["move_uci"] for p in report["plies"]] == [m.uci() for m in game.mainline_moves()]
    assert report["termination"] == "pgn_end"


def test_learned_vision_reads_every_ply_of_the_special_moves_game(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    """On the paper cell (tests/data/staunton_overhead.toml, its camera over the Staunton
    look, is not read exactly yet: docs/VISION.md)."""
    report = _play(start_service, bus_endpoint, tmp_path)
    game = chess.pgn.read_game(PGN.open())
    assert game is not None
    expected = [m.uci() for m in game.mainline_moves()]
    assert [p["move_uci"] for p in report["plies"]] == expected
    misread = [
        (p["ply"], p["move_uci"], p["detected_uci"])
        for p in report["plies"]
        if not p["detection_ok"]
    ]
    assert misread == [], misread


TOURNAMENT = ("--cell-file", str(ROOT / "deploy" / "cells" / "tournament.toml"))


def test_a_human_game_on_the_oblique_cell_is_read_from_its_images(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    """White is a person whose hand carries the pieces into the oblique RGB camera's view
    (put down with a person's scatter), black the robot; the learned vision reads every ply.
    Nc3, Nf3 and Rb1 are legal whatever black replies (no black piece reaches their squares,
    nor gives check, in two moves)."""
    report = _conduct(
        start_service,
        bus_endpoint,
        tmp_path,
        TOURNAMENT,
        *("--white", "human", "--max-plies", "6", "--movetime", "0.05"),
        stdin="Nc3\nNf3\nRb1\n",
    )
    plies = report["plies"]
    assert [p["actor"] for p in plies] == ["human", "robot"] * 3
    assert [plies[i]["move_uci"] for i in (0, 2, 4)] == ["b1c3", "g1f3", "a1b1"]
    misread = [(p["ply"], p["move_uci"], p["detected_uci"]) for p in plies if not p["detection_ok"]]
    assert misread == [], misread


def _image(a: np.ndarray) -> Image:
    return Image(
        width_px=a.shape[1],
        height_px=a.shape[0],
        encoding="mono8",
        stamp_s=0.0,
        data_b64=base64.b64encode(a.tobytes()).decode(),
    )


def test_the_learned_service_learns_from_the_first_known_position(
    start_service: ServiceStarter, bus_options: BusOptions
) -> None:
    start_service("vision", "--pipeline", "learned")
    cw = CellWorld(OVERHEAD)
    try:
        scene = Scene(cw.world, random.Random(0))
        scene.reset(chess.STARTING_FEN)
        start = cw.render()
        scene.play(chess.Board(), chess.Move.from_uci("e2e4"))
        after = cw.render()
    finally:
        cw.close()
    with client_session(bus_options) as s:
        cal = request(
            s, build(Routes.VISION_CALIBRATE), _image(start), CalibrateReply, timeout_s=20
        )
        # before a known position: the chequer is found, not which corner is a1
        assert cal.ok and cal.corners_px == () and "known position" in cal.detail
        with pytest.raises(BusError) as exc:
            request(
                s,
                build(Routes.VISION_READ_BOARD),
                ReadBoardRequest(image=_image(start)),
                ReadBoardReply,
                timeout_s=20,
            )
        assert exc.value.code == "no_board" and "expected_fen" in str(exc.value)
        first = request(
            s,
            build(Routes.VISION_READ_BOARD),
            ReadBoardRequest(image=_image(start), expected_fen=chess.STARTING_FEN),
            ReadBoardReply,
            timeout_s=20,
        )
        assert first.matches_expected is True
        with pytest.raises(BusError) as exc:
            request(
                s,
                build(Routes.VISION_READ_BOARD),
                ReadBoardRequest(
                    image=_image(start),
                    expected_fen=chess.STARTING_FEN,
                    off_centre_squares=("e2", "z9"),
                ),
                ReadBoardReply,
                timeout_s=20,
            )
        assert exc.value.code == "bad_request" and "'z9' is not a square" in str(exc.value)
        rep = request(
            s,
            build(Routes.VISION_DETECT_MOVE),
            DetectMoveRequest(
                fen_before=chess.STARTING_FEN, image_before=_image(start), image_after=_image(after)
            ),
            DetectMoveReply,
            timeout_s=20,
        )
        assert rep.move_uci == "e2e4", rep.reason
        board = request(
            s,
            build(Routes.VISION_READ_BOARD),
            ReadBoardRequest(image=_image(after), expected_fen=chess.STARTING_FEN),
            ReadBoardReply,
            timeout_s=20,
        )
        assert board.mismatched_squares == ("e2", "e4") and board.matches_expected is False
        assert board.placement == "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR"
        cal = request(
            s, build(Routes.VISION_CALIBRATE), _image(after), CalibrateReply, timeout_s=20
        )
        assert cal.ok and len(cal.corners_px) == 8


def test_a_first_image_of_another_position_is_a_mismatch_and_teaches_nothing() -> None:
    cw = CellWorld(OVERHEAD)
    try:
        Scene(cw.world, random.Random(0)).reset(chess.STARTING_FEN)
        start = cw.render()
    finally:
        cw.close()
    core = LearnedCore(intrinsics_for_cell(PAPER_CELL))
    moved = "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 1"
    read = core.read_board(start, moved)
    assert read.matches is False and read.mismatched == ("e2", "e4")
    assert not core.learned
    assert core.read_board(start, chess.STARTING_FEN).matches is True and core.learned


def test_the_learned_service_takes_only_the_cameras_intrinsics_from_a_cell() -> None:
    staunton = load_cell(STAUNTON)
    assert staunton.pieces.set == "staunton"  # another look, the same camera and board
    assert intrinsics_for_cell(staunton) == intrinsics_for_cell(PAPER_CELL)
    i = intrinsics_for_cell(PAPER_CELL)
    assert (i.width_px, i.height_px, i.fovy_deg, i.square_m) == (
        PAPER_CELL.camera.width_px,
        PAPER_CELL.camera.height_px,
        PAPER_CELL.camera.fovy_deg,
        PAPER_CELL.geometry.square_m,
    )


def test_a_first_detection_of_another_position_and_an_image_without_a_board_are_refused() -> None:
    cw = CellWorld(OVERHEAD)
    try:
        Scene(cw.world, random.Random(0)).reset(chess.STARTING_FEN)
        start = cw.render()
    finally:
        cw.close()
    core = LearnedCore(intrinsics_for_cell(PAPER_CELL))
    blank = np.full_like(start, 128)
    ok, corners, detail = core.calibrate(blank)
    assert not ok and corners == () and "corner" in detail
    moved = "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 1"
    with pytest.raises(PositionMismatch) as exc:
        core.detect_move(moved, start, start)
    assert exc.value.squares == ["e2", "e4"] and not core.learned


def test_the_staunton_look_in_gray_is_learned_and_its_start_read_exactly() -> None:
    """Boxwood on maple in gray, each piece's baked shadow on its own square and the next: a
    white rook in its shadow on a1 is white, read from its axis."""
    cell = load_cell(STAUNTON)
    world = World(SimConfig(cell=cell))
    try:
        world.reset(chess.STARTING_FEN)
        image = world.render()
    finally:
        world.close()
    assert image.ndim == 2
    core = LearnedCore(intrinsics_for_cell(cell))
    assert core.read_board(image, chess.STARTING_FEN).matches is True
    assert core.vision.read_board(image) == chess.Board().piece_map()
