"""The one orchestrator (`chessbot run`, which deploy/run_all.sh execs): the same options through
both doors, a single game laid out as a match of one board, options passed on to the services
that read them, refusals before anything starts, and a whole match continued with --resume."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.bus import RequestCount
from services.conductor.__main__ import build_parser as conductor_parser
from services.match.options import RunError, build_parser, parse
from services.match.plan import ServiceSpec, conductor_argv, supervised
from services.match.summary import replica_requests
from tests.conftest import ROOT, free_port

RUN_ALL = str(ROOT / "deploy" / "run_all.sh")
CHESSBOT = str(ROOT / ".venv" / "bin" / "chessbot")
OLD_RUN_ALL_OPTIONS = (
    "--bus",
    "--out",
    "--resume",
    "--seed",
    "--realtime",
    "--engine",
    "--engine-white",
    "--engine-black",
    "--pgn-in",
    "--zenoh-config",
    "--serve",
    "--robot",
    "--dialect",
    "--allow-remote",
    "--local-host",
    "--clean-camera",
    "--viewer",
    "--web",
    "--record-motion-hz",
    "--record-camera-hz",
    "--record-batch-s",
    "--boards",
    "--replicas",
    "--help",
)
"""Every option the bash run_all.sh read itself (its case patterns before issue 24)."""
PORTS = (7001, 7002)
"""Sink ports for layouts compared in pure tests (no socket is opened)."""


def _long(parser: object) -> set[str]:
    return {
        o
        for a in parser._actions  # type: ignore[attr-defined]
        for o in a.option_strings
        if o.startswith("--")
    }


def _specs(argv: list[str], caller: Path) -> dict[Path, list[ServiceSpec]]:
    req = parse(argv, caller)
    return supervised(req.plan, "py", req.options, PORTS[: len(req.plan.boards)])


def _argvs(argv: list[str], caller: Path) -> dict[str, tuple[str, ...]]:
    """Every process of a one-board run by name, the conductor's included."""
    req = parse(argv, caller)
    out = {s.name: s.argv for specs in _specs(argv, caller).values() for s in specs}
    out["conductor"] = tuple(
        conductor_argv(
            req.plan, req.plan.boards[0], "py", resume=False, cell_file=req.options.cell_file
        )
    )
    return out


def test_run_all_and_chessbot_run_take_the_same_options(tmp_path: Path) -> None:
    ours = _long(build_parser())
    assert set(OLD_RUN_ALL_OPTIONS) <= ours
    conductor = _long(conductor_parser())
    assert {"--max-plies", "--movetime", "--start-fen", "--skill-white"} <= conductor - ours
    helps = [
        subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=60)
        for cmd in (["bash", RUN_ALL, "--help"], [CHESSBOT, "run", "--help"])
    ]
    assert all(h.returncode == 0 and h.stderr == "" for h in helps), helps
    assert helps[0].stdout == helps[1].stdout
    for option in sorted(ours | conductor - {"--help"}):
        assert option in helps[0].stdout, option
    # A dry run of many options at once through both doors: accepted, nothing made.
    args = [
        "--check",
        "--out",
        "g",
        "--seed",
        "3",
        "--realtime",
        "0",
        "--engine",
        "stockfish",
        "--clean-camera",
        "--record-motion-hz",
        "10",
        "--record-batch-s",
        "2",
        "--max-plies",
        "3",
        "--movetime",
        "0.05",
        "--skill-white",
        "4",
        "--white",
        "robot",
    ]
    for extra in (
        [],
        ["--robot", "udp://127.0.0.1:9", "--dialect", "paper"],
        ["--serve", "--dialect", "tagged", "--web", "9999"],
        ["--boards", "3", "--replicas", "2"],
    ):
        for door in (["bash", RUN_ALL], [CHESSBOT, "run"]):
            run = subprocess.run(
                [*door, *args, *extra], cwd=tmp_path, capture_output=True, text=True, timeout=120
            )
            assert run.returncode == 0, (extra, run.stderr)
    assert list(tmp_path.iterdir()) == []


def test_a_single_game_and_one_board_have_the_same_supervisor_spec(tmp_path: Path) -> None:
    game = ["--out", "g", "--seed", "5", "--max-plies", "3", "--clean-camera"]
    single = _specs(game, tmp_path)
    assert single == _specs([*game, "--boards", "1"], tmp_path)
    assert list(single) == [tmp_path / "g" / "logs"]  # one supervisor for the whole game
    names = [s.name for s in single[tmp_path / "g" / "logs"]]
    assert names == ["router", "vision", "planner", "solver", "recorder", "sim"]
    one, board = parse(game, tmp_path), parse([*game, "--boards", "1"], tmp_path)
    assert conductor_argv(one.plan, one.plan.boards[0], "py", resume=False) == conductor_argv(
        board.plan, board.plan.boards[0], "py", resume=False
    )
    # --replicas makes even one board a match: its own directory under the match's.
    match = _specs([*game, "--boards", "1", "--replicas", "1"], tmp_path)
    assert list(match) == [tmp_path / "g" / "logs", tmp_path / "g" / "board1" / "logs"]


def test_conductor_options_the_orchestrator_does_not_know_are_passed_on(tmp_path: Path) -> None:
    argv = _argvs(
        [
            "--max-plies",
            "3",
            "--time-control",
            "300+3",
            "--no-draw-claims",
            "--movetime",
            "0.05",
            "--white",
            "human",
        ],
        tmp_path,
    )["conductor"]
    joined = " ".join(argv)
    assert "--max-plies 3 --time-control 300+3 --no-draw-claims --movetime 0.05" in joined
    assert "--white human" in joined


def test_cell_file_goes_to_the_services_that_read_it_only_when_given(tmp_path: Path) -> None:
    (tmp_path / "cell.toml").write_text("")
    readers = {"sim", "vision", "planner", "conductor"}
    for mode, gateway in (
        ([], None),
        (["--robot", "udp://127.0.0.1:9"], "gateway-hardware"),
        (["--serve"], "gateway-inbound"),
    ):
        given = _argvs([*mode, "--cell-file", "cell.toml"], tmp_path)
        want = readers - ({"sim"} if gateway == "gateway-hardware" else set()) | (
            {gateway} if gateway else set()
        )
        having = {name for name, argv in given.items() if "--cell-file" in argv}
        assert having == want, mode
        for name in having:
            argv = given[name]
            assert argv[argv.index("--cell-file") + 1] == str(tmp_path / "cell.toml")
        assert not any("--cell-file" in argv for argv in _argvs(mode, tmp_path).values())


def test_vision_pipeline_goes_to_every_vision_only_when_given(tmp_path: Path) -> None:
    for mode in ([], ["--boards", "2", "--replicas", "2"]):
        given = _argvs([*mode, "--vision-pipeline", "learned"], tmp_path)
        visions = [argv for name, argv in given.items() if name.startswith("vision")]
        assert visions and all(
            argv[argv.index("--pipeline") + 1] == "learned" for argv in visions
        ), mode
        assert not any(
            "--pipeline" in argv for name, argv in given.items() if not name.startswith("vision")
        )
        assert not any("--pipeline" in argv for argv in _argvs(mode, tmp_path).values())


def test_an_unknown_or_removed_vision_pipeline_is_refused(tmp_path: Path) -> None:
    line = _refused(tmp_path, "--vision-pipeline", "magic", "--out", "g")
    assert line == "run_all: --vision-pipeline magic: want learned"
    line = _refused(tmp_path, "--vision-pipeline", "classic", "--out", "g")
    assert line.startswith("run_all: --vision-pipeline classic: want learned (the classic")
    assert "was removed" in line


def test_zenoh_config_and_cell_reach_every_bus_service(tmp_path: Path) -> None:
    for mode in ([], ["--robot", "udp://127.0.0.1:9"], ["--serve"]):
        argvs = _argvs([*mode, "--zenoh-config", "z.json5", "--cell", "c7"], tmp_path)
        for name, argv in argvs.items():
            if name in ("router", "recorder"):  # the router listens on --bus; no bus for a sink
                assert "--zenoh-config" not in argv
                continue
            assert argv[argv.index("--zenoh-config") + 1] == str(tmp_path / "z.json5"), name
            assert argv[argv.index("--cell") + 1] == "c7", name


def _refused(tmp_path: Path, *args: str, env: dict[str, str] | None = None) -> str:
    before = sorted(p.name for p in tmp_path.iterdir())
    run = subprocess.run(
        ["bash", RUN_ALL, *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, **(env or {})},
    )
    assert run.returncode == 2, run.stdout + run.stderr
    lines = [line for line in run.stderr.splitlines() if not line.startswith("setup:")]
    assert len(lines) == 1 and run.stdout == "" and "Traceback" not in run.stderr, run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing made
    return lines[0]


def test_a_missing_cell_file_is_refused(tmp_path: Path) -> None:
    line = _refused(tmp_path, "--cell-file", "nowhere.toml", "--out", "g")
    assert line == f"run_all: --cell-file {tmp_path}/nowhere.toml: no such file"


def test_serve_on_a_taken_udp_port_is_refused_naming_it(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        line = _refused(
            tmp_path,
            "--serve",
            "--bus",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            "g",
            env={"CHESSBOT_GATEWAY_LISTEN": f"127.0.0.1:{port}"},
        )
    assert f"--serve: port {port} on 127.0.0.1 is taken" in line


def test_a_taken_bus_port_is_refused_naming_it(tmp_path: Path) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        for mode in (["--serve"], ["--max-plies", "0"]):
            line = _refused(tmp_path, *mode, "--bus", f"tcp/127.0.0.1:{port}", "--out", "g")
            assert f"--bus tcp/127.0.0.1:{port}: port {port} on 127.0.0.1 is taken" in line


def test_a_match_resumed_with_other_boards_or_a_game_with_boards_is_refused(tmp_path: Path) -> None:
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "run.json").write_text(json.dumps({"argv": ["--boards", "2"]}))
    with pytest.raises(RunError, match=r"--boards 3: the match in .* has 2 boards"):
        parse(["--resume", "m", "--boards", "3"], tmp_path)
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "state.json").write_text("{}")
    with pytest.raises(RunError, match="holds one game, not a match"):
        parse(["--resume", "g", "--boards", "2"], tmp_path)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "run.json").write_text("[]")
    with pytest.raises(RunError, match=r"run\.json there does not hold a match's options"):
        parse(["--resume", "bad"], tmp_path)
    resumed = parse(["--resume", "m", "--bus", "tcp/127.0.0.1:7450"], tmp_path)
    assert resumed.plan.resume and len(resumed.plan.boards) == 2
    assert resumed.plan.bus == "tcp/127.0.0.1:7450"  # given now: replaces the saved one


def _no_process_on(bus: str) -> bool:
    for _ in range(100):
        if not subprocess.run(["pgrep", "-f", bus], capture_output=True).stdout.strip():
            return True
        time.sleep(0.2)
    return False


@pytest.fixture
def killed_match(tmp_path: Path) -> Iterator[tuple[Path, str]]:
    """A 2-board match of 4 plies each, killed (the orchestrator and every process) once a
    board has played 2 plies."""
    out, bus = tmp_path / "m", f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [
            "bash",
            RUN_ALL,
            "--boards",
            "2",
            "--bus",
            bus,
            "--out",
            str(out),
            "--max-plies",
            "4",
            "--movetime",
            "0.05",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    assert proc.stdout is not None
    try:
        for line in proc.stdout:
            if "| ply   2" in line:
                break
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        assert _no_process_on(bus)
        yield out, bus
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_a_killed_match_continues_with_resume(killed_match: tuple[Path, str]) -> None:
    out, bus = killed_match
    unfinished = [
        b
        for b in ("board1", "board2")
        if not (out / b / "report.json").is_file()
        or len(json.loads((out / b / "report.json").read_text())["plies"]) < 4
    ]
    assert unfinished  # killed before every game was over
    done = subprocess.run(
        ["bash", RUN_ALL, "--resume", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((out / "match.json").read_text())
    assert summary["complete"] and summary["boards"] == 2
    for board in ("board1", "board2"):
        report = json.loads((out / board / "report.json").read_text())
        assert [p["ply"] for p in report["plies"]] == [1, 2, 3, 4], board
    assert any(
        f"{b}   | resuming" in done.stdout or f"{b}  | resuming" in done.stdout for b in unfinished
    ), done.stdout
    assert _no_process_on(bus)


def test_a_replica_counts_its_requests_per_cell_across_restarts(tmp_path: Path) -> None:
    path = tmp_path / "vision-r1.requests.json"
    first = RequestCount(path)
    for cell in ("board1", "board2", "board1"):
        first.add(cell)
    assert json.loads(path.read_text()) == {"requests": 3, "by_cell": {"board1": 2, "board2": 1}}
    restarted = RequestCount(path)  # the supervisor's next run of the same replica
    restarted.add("board2")
    assert json.loads(path.read_text())["by_cell"] == {"board1": 2, "board2": 2}
    (tmp_path / "junk.requests.json").write_text("[1, 2]")
    assert RequestCount(tmp_path / "junk.requests.json").by_cell == {}
    assert [
        (r.replica, r.requests)
        for r in replica_requests(
            {"vision-r1": json.loads(path.read_text()), "junk": {"by_cell": [1]}}
        )
    ] == [("junk", 0), ("vision-r1", 4)]


def test_a_hardware_robot_gets_the_workspace_monitor_and_a_paper_one_says_so_once(
    tmp_path: Path,
) -> None:
    from services.gateway.monitor import PAPER_LINE
    from services.match.__main__ import start_notes

    robot = ["--robot", "udp://127.0.0.1:9"]
    for extra, on in (
        ([], False),
        (["--white", "human"], True),
        (["--white", "human", "--safety-monitor", "off"], False),
        (["--safety-monitor", "on"], True),
    ):
        argv = _argvs([*robot, *extra], tmp_path)["gateway-hardware"]
        assert ("--safety-monitor" in argv) == on, extra
    tagged = parse([*robot, "--white", "human", "--out", str(tmp_path / "t")], tmp_path)
    assert start_notes(tagged) == []
    for paper in (["--robot", "udp://127.0.0.1:9?dialect=paper"], [*robot, "--dialect", "paper"]):
        req = parse([*paper, "--white", "human", "--out", str(tmp_path / "p")], tmp_path)
        assert start_notes(req) == [PAPER_LINE]
