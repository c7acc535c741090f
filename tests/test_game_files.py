"""state.json through the typed codec: anything that is not a valid state is refused in one
line naming the field, and a ply confirmed by a board read after --resume says so."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import chess
import pytest

from schemas.messages import Actor, GameOptions, PlyRecord, PlyTiming
from services.conductor import persistence
from services.conductor.game import Game
from tests.conftest import ROOT, ServiceStarter


def _row(ply: int, uci: str, *, actor: Actor = "robot", vision_ms: float = 1.0) -> PlyRecord:
    return PlyRecord(
        ply=ply,
        color="white" if ply % 2 else "black",
        actor=actor,
        move_uci=uci,
        san=uci,
        detected_uci=uci,
        detection_ok=True,
        detection_confidence=0.9,
        fen_after="",
        placement_error_mm={"whitepawn5": 0.1 * ply},
        faults=(),
        timing=PlyTiming(vision_ms=vision_ms, solver_ms=2.0, plan_ms=3.0, motion_s=4.0, wall_s=0.5),
    )


def _saved(tmp_path: Path) -> dict[str, Any]:
    game = Game.new(options=GameOptions(white="human", black="robot"))
    game.record.plies.append(_row(1, "e2e4", actor="human"))
    game.advance(chess.Move.from_uci("e2e4"), by_robot=False)
    game.record.pending_uci = "e7e5"
    persistence.save(tmp_path, game, {})
    raw: dict[str, Any] = json.loads((tmp_path / persistence.STATE_FILE).read_text())
    return raw


def test_a_saved_state_is_a_typed_message_and_loads_back(tmp_path: Path) -> None:
    raw = _saved(tmp_path)
    assert raw["kind"] == "game_record" and raw["options"]["white"] == "human"
    game = persistence.load(tmp_path)
    assert game.record.moves_uci == ["e2e4"] and game.record.pending_uci == "e7e5"
    assert game.record.plies[0].timing.execute_wall_s == 0.0  # defaults filled in


def test_state_text_is_the_full_encoding_while_rows_are_added_or_replaced() -> None:
    """state.json and report.json reuse each ply row's encoding: the texts stay exactly the
    whole record's, and a row replaced after it was saved is saved as it is now."""
    game = Game.new()

    def full() -> str:
        return json.dumps(json.loads(game.record.to_message().to_json()), indent=1) + "\n"

    def report() -> str:
        return json.dumps(persistence.report(game), indent=1) + "\n"

    texts = persistence.ReportTexts()
    assert game.record.to_json() == full() and texts.text(game) == report()
    for ply, uci in enumerate(("e2e4", "e7e5", "g1f3", "b8c6"), start=1):
        game.record.plies.append(_row(ply, uci))
        game.advance(chess.Move.from_uci(uci), by_robot=True)
        assert game.record.to_json() == full()
        assert texts.text(game) == report() == persistence.report_text(game)
    assert json.loads(texts.text(game))["recentrings"] == 0
    plies = game.record.plies
    plies[1] = replace(plies[1], faults=("repaired: something",))
    plies[2] = replace(
        plies[2], faults=("repaired: whitepawn5 on e4 was 4.6 mm off centre; re-centred",)
    )
    assert "repaired: something" in game.record.to_json()
    assert game.record.to_json() == full() and texts.text(game) == report()
    assert json.loads(texts.text(game))["recentrings"] == 1
    plies[3] = replace(plies[3], timing=replace(plies[3].timing, vision_ms=7.25))
    assert '"vision_ms": 7.25' in game.record.to_json() and '"vision_ms": 7.25' in texts.text(game)
    del plies[3]
    assert game.record.to_json() == full() and texts.text(game) == report()


def test_a_report_row_keeps_the_documented_key_order() -> None:
    row = persistence.report_row(_row(1, "e2e4"))
    assert list(row) == list(persistence.ROW_KEYS) and "safety" not in row
    assert list(row["timing"]) == list(persistence.TIMING_KEYS)
    assert set(persistence.TIMING_KEYS) == {f.name for f in fields(PlyTiming)}
    assert set(persistence.ROW_KEYS) | {"safety"} == {f.name for f in fields(PlyRecord)}


def _set(raw: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    node: Any = raw
    *parents, last = path.split(".")
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]
    node[int(last) if last.isdigit() else last] = value
    return raw


def test_the_report_carries_the_supervisors_restarts_as_they_stand(tmp_path: Path) -> None:
    game = Game.new()
    log = tmp_path / "restarts.jsonl"
    persistence.save(tmp_path, game, {}, restarts_log=log)
    report = json.loads((tmp_path / persistence.REPORT_FILE).read_text())
    assert "service_restarts" not in report  # no log yet: no restarts key, as before
    entry = {"service": "vision", "exit": -9, "backoff_s": 0.5, "wall_time": 1.7e9}
    log.write_text(json.dumps(entry) + "\n" + '{"service": "plan')  # a line being written
    persistence.save(tmp_path, game, {}, restarts_log=log)
    report = json.loads((tmp_path / persistence.REPORT_FILE).read_text())
    assert report["service_restarts"] == [entry] and report["plies"] == []


@pytest.mark.parametrize(
    "content, field",
    [
        ("", "is empty"),
        ("[]", "payload is not a JSON object"),
        ("null", "payload is not a JSON object"),
        ("{", "payload is not JSON"),
        ('{"moves_uci": []}', "expected a 'game_record' message, got kind None"),
        (("moves_uci", 5), "game_record.moves_uci: expected a list"),
        (("options.white", "alien"), "game_record.options.white: 'alien' is not one of"),
        (("plies.0.timing.vision_ms", "fast"), "game_record.plies[0].timing.vision_ms: expected a"),
        (("plies.0.confirmed_by", "guess"), "game_record.plies[0].confirmed_by"),
        (("tray_used.w", 1.5), "game_record.tray_used.w: expected an integer"),
        (("pending_uci", "e7e4"), "pending_uci 'e7e4' is not a legal move in the saved position"),
        (("moves_uci", ["e2e5"]), "moves_uci[0] 'e2e5' is not a legal move"),
        (("pieces.e4", None), "game_record.pieces.e4: expected a string"),
        (("start_fen", "nonsense"), "start_fen 'nonsense'"),
        (("state_version", 1), "state_version 1 is not 2"),
        (("surprise", 1), "unknown field(s) surprise"),
        (("clocks_s", {"red": 3.0}), "clocks_s: red is not a colour (white, black)"),
    ],
)
def test_anything_but_a_valid_state_is_refused_naming_the_field(
    tmp_path: Path, content: str | tuple[str, Any], field: str
) -> None:
    raw = _saved(tmp_path)
    text = content if isinstance(content, str) else json.dumps(_set(raw, *content))
    (tmp_path / persistence.STATE_FILE).write_text(text)
    with pytest.raises(ValueError) as info:
        persistence.load(tmp_path)
    message = str(info.value)
    assert field in message and "\n" not in message
    assert (tmp_path / persistence.STATE_FILE).read_text() == text  # nothing lost


def _conductor(bus_endpoint: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "services.conductor",
            "--bus",
            bus_endpoint,
            "--movetime",
            "0.05",
            *args,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_a_ply_executed_before_a_crash_is_confirmed_by_a_board_read(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    for name in ("sim", "vision", "planner", "solver"):
        start_service(name)
    first = _conductor(bus_endpoint, "--out", str(tmp_path), "--max-plies", "1")
    assert first.returncode == 0, first.stderr
    state = tmp_path / persistence.STATE_FILE
    after_one = json.loads(state.read_text())
    after_one["options"]["max_plies"] = 2
    state.write_text(json.dumps(after_one))
    second = _conductor(bus_endpoint, "--resume", str(tmp_path))  # the robot plays ply 2
    assert second.returncode == 0, second.stderr
    move_2 = json.loads(state.read_text())["moves_uci"][1]
    # The state of a conductor that crashed after ply 2 was executed, before it was confirmed.
    state.write_text(json.dumps({**after_one, "pending_uci": move_2}))
    third = _conductor(bus_endpoint, "--resume", str(tmp_path))
    assert third.returncode == 0, third.stderr
    assert "ok (board read)" in third.stdout
    rows = json.loads((tmp_path / persistence.REPORT_FILE).read_text())["plies"]
    assert [r["move_uci"] for r in rows] == json.loads(state.read_text())["moves_uci"]
    assert rows[0]["confirmed_by"] == "detection" and rows[0]["detected_uci"] == rows[0]["move_uci"]
    assert rows[1]["move_uci"] == move_2
    assert rows[1]["confirmed_by"] == "board_read" and rows[1]["detected_uci"] is None
    # No detection ran for it: nothing says one did (not a detection with confidence 1.0).
    assert rows[1]["detection_ok"] is None and rows[1]["detection_confidence"] is None
    _assert_round_trips(tmp_path)


def _assert_round_trips(game_dir: Path, restarts_log: Path | None = None) -> None:
    """The typed model reproduces a recorded game's files byte for byte: state.json loaded
    into the typed record and dumped again, and report.json made from that record."""
    state = (game_dir / persistence.STATE_FILE).read_text()
    report = (game_dir / persistence.REPORT_FILE).read_text()
    game = persistence.load(game_dir)
    assert all(isinstance(p, PlyRecord) for p in game.record.plies) and game.record.plies
    assert isinstance(game.record.options, GameOptions)
    assert game.record.to_json() == state
    assert persistence.report_text(game, persistence.read_restarts(restarts_log)) == report


def test_the_typed_model_round_trips_a_recorded_games_files_byte_for_byte(
    start_service: ServiceStarter, bus_endpoint: str, tmp_path: Path
) -> None:
    for name in ("sim", "vision", "planner", "solver"):
        start_service(name)
    log = tmp_path / "restarts.jsonl"
    log.write_text(
        json.dumps({"service": "vision", "exit": -9, "backoff_s": 0.5, "wall_time": 1.7e9}) + "\n"
    )
    out = tmp_path / "game"
    done = _conductor(
        bus_endpoint,
        "--out",
        str(out),
        "--max-plies",
        "3",
        "--time-control",
        "300+2",
        "--restarts-log",
        str(log),
    )
    assert done.returncode == 0, done.stderr
    report = json.loads((out / persistence.REPORT_FILE).read_text())
    assert len(report["plies"]) == 3 and report["service_restarts"][0]["service"] == "vision"
    assert all(p["clock_s"] is not None for p in report["plies"])
    _assert_round_trips(out, log)
