"""The geometry of both shipped cells plays a robot-vs-robot game to its end, every real process
on a real bus started with --cell-file.

Until vision reads the new look, the tournament cell is played with its geometry (board, piece
sizes, arms, trays, magnet) and the look vision reads today: the `shapes` set, the paper's grays
and headlight, and an overhead gray camera (a test cell written from tournament.toml).

No ply is confirmed wrong; a promotion whose type the learned vision refuses (it types black's
promotions on rank 1 from the start pieces on rank 8, seen from the other side) is confirmed by
the full-board read that follows, as the conductor does for any refused ply.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import chess.pgn
import pytest

from services.common.cell import load_cell
from tests.cell_toml import toml_lines
from tests.conftest import ROOT, ServiceStarter
from tests.placement import PLACEMENT_BOUND_MM, physics_faults

CELLS = ROOT / "deploy" / "cells"
SPECIAL = ROOT / "tests" / "data" / "special_moves.pgn"
"""En passant, capture-promotions (queen and knight), both castlings: trays and reserve too."""


def geometry_cell(source: Path, out: Path) -> Path:
    """A cell with `source`'s geometry and today's look, seen straight from above in gray."""
    data = tomllib.loads(source.read_text())
    half_plate = 4 * data["board"]["square_m"] + data["board"]["border_m"]
    keep: dict[str, Any] = {
        "name": f"{source.stem}-geometry",
        "board": {k: data["board"][k] for k in ("square_m", "border_m")},
        "pieces": {
            "set": "shapes",
            "height_m": data["pieces"]["height_m"],
            "base_m": data["pieces"]["base_m"],
        },
        # The paper's camera, raised so that the board fills the same share of the image.
        "camera": {
            "position_m": [0.0, 0.0, 1.2 * half_plate / 0.238],
            "look_at_m": [0, 0, 0],
            "up": [0, 1, 0],
            "width_px": 250,
            "height_px": 250,
            "color": "gray",
        },
        "arms": data["arms"],
        "trays": data["trays"],
        "magnet": data["magnet"],
    }
    out.write_text("\n".join(toml_lines(keep)) + "\n")
    return out


@pytest.mark.parametrize("name", ["paper", "tournament"])
def test_the_geometry_of_a_shipped_cell_plays_a_game(
    name: str, start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    source = CELLS / f"{name}.toml"
    cell_file = source if name == "paper" else geometry_cell(source, tmp_path / "cell.toml")
    cell = load_cell(cell_file)
    assert cell.geometry == load_cell(source).geometry
    for service in ("sim", "vision", "planner"):
        start_service(service, "--cell-file", str(cell_file))
    start_service("solver")
    out = tmp_path / "game"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.conductor",
            "--bus",
            bus_endpoint,
            "--pgn-in",
            str(SPECIAL),
            "--out",
            str(out),
            "--cell-file",
            str(cell_file),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    game = chess.pgn.read_game(SPECIAL.open())
    assert game is not None
    assert [p["move_uci"] for p in report["plies"]] == [m.uci() for m in game.mainline_moves()]
    assert report["termination"] == "pgn_end"
    # No move is confirmed wrong. Only a promotion's type may be refused (black's, typed from
    # the start pieces seen at the board's far side), and then a full-board read confirms it.
    assert [
        p["ply"] for p in report["plies"] if p["detected_uci"] not in (None, p["move_uci"])
    ] == []
    refused = [(p["move_uci"], p["confirmed_by"]) for p in report["plies"] if not p["detection_ok"]]
    assert [(uci, "board_read") for uci, _ in refused if len(uci) == 5] == refused
    faults = [f for p in report["plies"] for f in p["faults"]] + report["faults"]
    resync = [f for f in faults if f.startswith(("detection:", "resync:"))]
    assert len(resync) == 2 * len(refused)
    assert physics_faults([f for f in faults if f not in resync]) == []
    assert report["recentrings"] == len(faults) - len(resync)
    worst = max(err for p in report["plies"] for err in p["placement_error_mm"].values())
    assert worst <= PLACEMENT_BOUND_MM
    assert report["cell"] == {"name": cell.name, "path": str(cell_file.resolve())}
    pgn = (out / "game.pgn").read_text()
    assert f'[Cell "{cell.name}"]' in pgn
