"""Faults during a match: kill -9 of a vision replica, of one board's sim and of another
board's conductor, each at a board's ply, in one 3-board match. Every game completes (the
killed conductor resumes its own game from its directory), the restarts are listed where they
belong, and the boards that lost nothing of their own carry no fault."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from schemas.messages import MatchSummary
from tests.conftest import ROOT, free_port
from tests.placement import physics_faults

PLIES = 8
KILL_AT_PLY = 3
"""Each victim is killed when its board has printed this many plies (the replica: board 1's)."""
PLY_LINE = re.compile(r"^(board\d+) +\| ply +\d+ ")


@dataclass
class FaultMatch:
    out: Path
    returncode: int
    output: str
    killed: dict[str, int] = field(default_factory=dict)
    """victim -> pid it had when killed."""


def victims(bus: str) -> dict[str, tuple[str, str]]:
    """victim -> (the board whose plies time its kill, the pgrep pattern of its process)."""
    return {
        "vision-r1": ("board1", f"services.vision --bus {bus} --replica r1"),
        "sim of board2": ("board2", f"services.sim --bus {bus} --cell board2 "),
        "conductor of board3": ("board3", f"services.conductor --bus {bus} --cell board3 "),
    }


def pid_of(pattern: str) -> int | None:
    found = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True)
    pids = [int(p) for p in found.stdout.split()]
    return pids[0] if len(pids) == 1 else None


@pytest.fixture(scope="module")
def fault_match(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultMatch]:
    out = tmp_path_factory.mktemp("faults") / "m"
    bus = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [
            "bash",
            "deploy/run_all.sh",
            "--boards",
            "3",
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
            "--skill-white",
            "3",
            "--skill-black",
            "3",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    lines: list[str] = []
    plies: Counter[str] = Counter()
    killed: dict[str, int] = {}
    pending = victims(bus)
    timer = threading.Timer(900, proc.kill)  # bounded: a hung match fails, never hangs
    timer.start()
    try:
        for line in proc.stdout:
            lines.append(line)
            match = PLY_LINE.match(line)
            if match is None:
                continue
            plies[match.group(1)] += 1
            for name, (board, pattern) in list(pending.items()):
                if plies[board] < KILL_AT_PLY:
                    continue
                if board == "board3":
                    time.sleep(0.2)  # into the next ply: the resumed game re-checks it
                pid = pid_of(pattern)
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)
                    killed[name] = pid
                    del pending[name]
        proc.wait()
    finally:
        timer.cancel()
    yield FaultMatch(out, proc.returncode, "".join(lines), killed)


def _report(m: FaultMatch, board: int) -> dict:  # type: ignore[type-arg]
    return json.loads((m.out / f"board{board}" / "report.json").read_text())  # type: ignore[no-any-return]


def test_every_game_completes_after_the_kills(fault_match: FaultMatch) -> None:
    m = fault_match
    assert set(m.killed) == set(victims("")), f"not all killed: {m.killed}\n{m.output}"
    assert m.returncode == 0, m.output
    summary = MatchSummary.from_json((m.out / "match.json").read_text())
    assert summary.complete
    for g in summary.games:
        report = _report(m, g.board)
        assert report["termination"] == "max_plies" and len(report["plies"]) == PLIES
        assert g.plies_misread == (), report["plies"]
        assert g.plies_read_right + g.plies_board_read == PLIES


def test_each_restart_is_listed_where_it_belongs(fault_match: FaultMatch) -> None:
    m = fault_match
    summary = MatchSummary.from_json((m.out / "match.json").read_text())
    assert [(r.service, r.exit) for r in summary.pool_restarts] == [("vision-r1", -9)]
    board1, board2, board3 = summary.games
    assert [(r.service, r.exit) for r in board2.service_restarts] == [("sim", -9)]
    assert [r["service"] for r in _report(m, 2)["service_restarts"]] == ["sim"]
    assert any("re-synchronised" in f for f in _report(m, 2)["faults"]), _report(m, 2)
    assert board3.conductor_resumes == 1 and "board3  | resuming" in m.output
    assert (board1.conductor_resumes, board2.conductor_resumes) == (0, 0)
    assert board1.service_restarts == () and board3.service_restarts == ()


def test_a_replica_death_costs_no_board_a_fault(fault_match: FaultMatch) -> None:
    """Board 1 lost only the shared replica: nothing of its own, and it carries no fault;
    board 3 carries none but its own resume's (none at all when the kill fell between plies)."""
    board1, board3 = _report(fault_match, 1), _report(fault_match, 3)
    assert board1["faults"] == []
    assert all(not physics_faults(p["faults"]) for p in board1["plies"])
    faults3 = physics_faults([f for p in board3["plies"] for f in p["faults"]] + board3["faults"])
    assert all(f.startswith("resume") for f in faults3), faults3
