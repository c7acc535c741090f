"""`run_all.sh --boards N`: a 3-board match of short games on one bus, every process real.
One match serves every assertion on its outputs (module-scoped fixture); refusals are checked
on their own, before anything starts."""

from __future__ import annotations

import io
import json
import re
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import chess.pgn
import pytest

from schemas.messages import MatchSummary
from services.replay.recording_file import entity_roots, moves_in_recording
from tests.conftest import ROOT, free_port

BOARDS = 3
PLIES = 4
SEED = 20


@dataclass(frozen=True)
class Match:
    out: Path
    bus: str
    returncode: int
    output: str


def run_all(*args: str, timeout_s: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", "deploy/run_all.sh", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


@pytest.fixture(scope="module")
def match(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Match]:
    out = tmp_path_factory.mktemp("match") / "m"
    bus = f"tcp/127.0.0.1:{free_port()}"
    done = run_all(
        "--boards",
        str(BOARDS),
        "--replicas",
        "2",
        "--bus",
        bus,
        "--out",
        str(out),
        "--max-plies",
        str(PLIES),
        "--movetime",
        "0.05",
        "--seed",
        str(SEED),
        "--skill-white",
        "3",
        "--skill-black",
        "3",
    )
    yield Match(out, bus, done.returncode, done.stdout + done.stderr)


def test_every_board_plays_its_game_to_the_end_read_right_by_vision(match: Match) -> None:
    assert match.returncode == 0, match.output
    for i in range(1, BOARDS + 1):
        board = match.out / f"board{i}"
        report = json.loads((board / "report.json").read_text())
        assert report["termination"] == "max_plies"
        assert len(report["plies"]) == PLIES
        assert all(p["detected_uci"] == p["move_uci"] for p in report["plies"]), report["plies"]
        state = json.loads((board / "state.json").read_text())
        assert state["options"]["seed"] == SEED + i - 1
        pgn = chess.pgn.read_game(io.StringIO((board / "game.pgn").read_text()))
        assert pgn is not None
        moves = [m.uci() for m in pgn.mainline_moves()]
        assert moves == [p["move_uci"] for p in report["plies"]]
        recording = board / "recording.rrd"
        assert moves_in_recording(recording) == moves
        assert {"scene", "camera", "game", "vision"} <= entity_roots(recording)  # replicas' too
        plies = re.findall(rf"^board{i} +\| ply +\d+ ", match.output, re.M)
        assert len(plies) == PLIES, match.output


def test_match_outputs_hold_every_game_a_crosstable_and_the_figures(match: Match) -> None:
    summary = MatchSummary.from_json((match.out / "match.json").read_text())
    assert summary.complete and summary.boards == BOARDS and summary.plies == BOARDS * PLIES
    assert [g.board for g in summary.games] == [1, 2, 3]
    for g in summary.games:
        assert g.plies_read_right == g.plies == PLIES and g.plies_misread == ()
        assert g.motion_s > 0 and g.wall_s > 0 and g.conductor_resumes == 0
    stream = io.StringIO((match.out / "match.pgn").read_text())
    games = [chess.pgn.read_game(stream) for _ in range(BOARDS)]
    assert chess.pgn.read_game(stream) is None
    for i, game in enumerate(games, start=1):
        assert game is not None and game.headers["Board"] == str(i)
        assert game.headers["Round"] == "1"
        report = json.loads((match.out / f"board{i}" / "report.json").read_text())
        assert [m.uci() for m in game.mainline_moves()] == [p["move_uci"] for p in report["plies"]]
    for replica in ("r1", "r2"):  # the boards' plans were spread over both replicas
        log = (match.out / "logs" / f"planner-{replica}.log").read_text()
        assert "planned in" in log, replica
    requests = {r.replica: r for r in summary.replica_requests}
    assert sorted(requests) == [
        f"{s}-{r}" for s in ("planner", "solver", "vision") for r in ("r1", "r2")
    ]
    cells = {f"board{i}" for i in range(1, BOARDS + 1)}
    for service in ("planner", "solver", "vision"):  # each asked at least once a ply
        counts = [requests[f"{service}-{r}"] for r in ("r1", "r2")]
        assert sum(c.requests for c in counts) >= BOARDS * PLIES, counts
        assert all(c.requests == sum(c.by_cell.values()) for c in counts)
        assert set().union(*(c.by_cell for c in counts)) == cells
    crosstable = (match.out / "crosstable.txt").read_text()
    assert all(row.player in crosstable for row in summary.crosstable)
    assert sum(row.games for row in summary.crosstable) == 2 * BOARDS
    assert "every game ran to its end" in match.output


def test_the_boards_play_different_games_from_their_seeds(match: Match) -> None:
    games = {
        tuple(
            p["move_uci"]
            for p in json.loads((match.out / f"board{i}" / "report.json").read_text())["plies"]
        )
        for i in range(1, BOARDS + 1)
    }
    assert len(games) > 1, games


def test_the_match_leaves_no_process_behind(match: Match) -> None:
    assert match.returncode == 0, match.output
    leftovers = subprocess.run(["pgrep", "-f", match.bus], capture_output=True, text=True)
    assert leftovers.stdout.strip() == ""


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--boards", "2", "--white", "human"), "--white human"),
        (("--boards", "2", "--serve"), "--serve"),
        (("--boards", "3", "--robot", "udp://127.0.0.1:9"), "--robot"),
        (("--replicas", "2", "--viewer"), "--viewer"),
        (("--boards", "0"), "--boards '0'"),
        (("--boards", "2", "--replicas", "9"), "--replicas '9'"),
    ],
)
def test_what_a_match_cannot_do_is_refused_before_anything_starts(
    tmp_path: Path, args: tuple[str, ...], words: str
) -> None:
    out = tmp_path / "m"
    done = run_all(*args, "--out", str(out), timeout_s=120)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert words in lines[-1] and not out.exists(), done.stderr
