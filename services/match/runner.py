"""Runs a planned game or match: one supervisor for the shared processes, one per board for its
own (a single game's are one), and every board's conductor at once, each resumed from its own
game directory when a signal kills it; then writes the match outputs. The processes and their
layout come from services.match.plan; the outputs from services.match.summary. A single game's
conductor has the terminal (a human types moves into it); a match's lines are prefixed with
their board's cell.

Each supervisor is started with PR_SET_PDEATHSIG, so a runner killed outright takes them (and
so every service) with it; conductors get the same.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from schemas.messages import MatchSummary
from services.common import jsonl, recording, run_options
from services.common.loopback import free_port
from services.common.process import die_with_parent
from services.match import summary as s
from services.match.plan import (
    MAX_RESUMES,
    RESTARTS_FILE,
    Board,
    MatchPlan,
    ServiceOptions,
    ServiceSpec,
    conductor_argv,
    supervised,
    supervisor_spec,
)

STOP_WAIT_S = 60.0
MATCH_JSON, MATCH_PGN, CROSSTABLE = "match.json", "match.pgn", "crosstable.txt"
REQUESTS_SUFFIX = ".requests.json"
"""A replica's count of answered requests in the match's logs/ (services.common.bus)."""


@dataclass
class BoardRun:
    """A board while it plays: its sink, its supervisor, its conductor's runs."""

    board: Board
    sink_port: int
    recording_id: str
    conductor: subprocess.Popen[str] | None = None
    exit_code: int = 1
    resumes: int = 0
    wall_s: float = 0.0
    thread: threading.Thread | None = field(default=None, repr=False)

    @property
    def recording_env(self) -> dict[str, str]:
        return {
            recording.RERUN_URL_ENV: recording.sink_url(self.sink_port),
            recording.RECORDING_ID_ENV: self.recording_id,
        }


class MatchRunner:
    """Start, watch and stop one match."""

    def __init__(self, plan: MatchPlan, options: ServiceOptions, *, python: str = sys.executable):
        self.plan = plan
        self.options = options
        self.python = python
        self.stopping = threading.Event()
        self._print_lock = threading.Lock()
        self.supervisors: list[subprocess.Popen[bytes]] = []
        stamp = f"{int(time.time())}-{os.getpid()}"
        self.runs = [
            BoardRun(
                board=b,
                sink_port=free_port(),
                recording_id=_recording_id(b, f"chessbot-{stamp}-{b.cell}"),
            )
            for b in plan.boards
        ]

    def say(self, prefix: str, line: str) -> None:
        """One whole line of output, never interleaved with another board's; a single game's
        own notes go to standard error, as `run_all: ...`."""
        with self._print_lock:
            if self.plan.single:
                print(f"run_all: {line}", file=sys.stderr, flush=True)
            else:
                print(f"{prefix:<8}| {line}", flush=True)

    def _supervisor(
        self, spec_services: list[ServiceSpec], logs: Path, env: dict[str, str]
    ) -> subprocess.Popen[bytes]:
        logs.mkdir(parents=True, exist_ok=True)
        spec = logs / "supervisor.json"
        spec.write_text(json.dumps(supervisor_spec(spec_services), indent=1) + "\n")
        with (logs / "supervisor.log").open("ab") as log:
            return subprocess.Popen(
                [self.python, "-m", "services.supervisor", "--spec", str(spec)],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env={**os.environ, **env},
                preexec_fn=die_with_parent(os.getpid()),
            )

    def start(self) -> None:
        """The shared processes, then every board's own. In a match the replicas record each
        board's part into that board's sink (CHESSBOT_CELL_RECORDINGS); in a single game every
        service records into the one sink."""
        cells = {
            r.board.cell: {"url": recording.sink_url(r.sink_port), "recording_id": r.recording_id}
            for r in self.runs
        }
        by_logs = {r.board.logs: r for r in self.runs}
        pool_env = {
            recording.CELL_RECORDINGS_ENV: json.dumps(cells),
            run_options.REQUESTS_DIR_ENV: str(self.plan.logs),
        }
        for run in self.runs:
            run.board.game_dir.mkdir(parents=True, exist_ok=True)
            (run.board.game_dir / "recording_id").write_text(run.recording_id + "\n")
        groups = supervised(self.plan, self.python, self.options, [r.sink_port for r in self.runs])
        for logs, specs in groups.items():
            board = by_logs.get(logs)
            env = board.recording_env if board is not None else pool_env
            self.supervisors.append(self._supervisor(specs, logs, env))

    def _play(self, run: BoardRun) -> None:
        """The board's conductor to the end of its game, resumed when a signal kills it."""
        started = time.monotonic()
        log_path = run.board.logs / "conductor.log"
        resume = self.plan.resume and (run.board.game_dir / "state.json").is_file()
        while not self.stopping.is_set():
            argv = conductor_argv(
                self.plan, run.board, self.python, resume=resume, cell_file=self.options.cell_file
            )
            env = {**os.environ, **run.recording_env}
            if self.plan.single:  # the terminal's: a human types moves into it
                proc = subprocess.Popen(
                    argv, text=True, env=env, preexec_fn=die_with_parent(os.getpid())
                )
                run.conductor = proc
                run.exit_code = proc.wait()
            else:
                with log_path.open("a") as log:
                    proc = subprocess.Popen(
                        argv,
                        stdout=subprocess.PIPE,
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                        text=True,
                        env=env,
                        preexec_fn=die_with_parent(os.getpid()),
                    )
                    run.conductor = proc
                    self._relay(run, proc.stdout, log)
                    run.exit_code = proc.wait()
            killed = run.exit_code < 0 and run.exit_code != -signal.SIGINT
            if (
                not killed
                or self.stopping.is_set()
                or run.resumes >= MAX_RESUMES
                or not (run.board.game_dir / "state.json").is_file()
            ):
                break
            run.resumes += 1
            resume = True
            self.say(
                run.board.cell,
                f"the conductor died (signal {-run.exit_code}); resuming from {run.board.game_dir}",
            )
        run.wall_s = time.monotonic() - started

    def _relay(self, run: BoardRun, stream: IO[str] | None, log: IO[str]) -> None:
        if stream is None:
            return
        for line in stream:
            log.write(line)
            log.flush()
            self.say(run.board.cell, line.rstrip("\n"))

    def play(self) -> None:
        """Every board at once; returns when every board's game is over (or stop() was
        called)."""
        for run in self.runs:
            run.thread = threading.Thread(
                target=self._play, args=(run,), name=run.board.cell, daemon=True
            )
            run.thread.start()
        for run in self.runs:
            assert run.thread is not None
            while run.thread.is_alive():
                run.thread.join(timeout=0.5)

    def stop(self) -> None:
        """Ask every conductor to stop (SIGINT/SIGTERM of the match)."""
        self.stopping.set()
        for run in self.runs:
            if run.conductor is not None and run.conductor.poll() is None:
                run.conductor.terminate()

    def serve(self) -> int:
        """Wait for the supervisors (--serve: nothing is played); the first one's exit code,
        non-zero when it gave up on a service."""
        while not self.stopping.is_set():
            for proc in self.supervisors:
                code = proc.poll()
                if code is not None:
                    return code
            self.stopping.wait(0.2)
        return 0

    def shut_down(self) -> None:
        """The shared replicas first (they flush into the boards' sinks), then each board's
        supervisor, whose sink stops last."""
        for proc in self.supervisors:
            _stop(proc)

    def outcomes(self) -> list[s.BoardOutcome]:
        out = []
        for run in self.runs:
            d = run.board.game_dir
            report = _read_json(d / "report.json")
            pgn = (d / "game.pgn").read_text() if (d / "game.pgn").is_file() else None
            out.append(
                s.BoardOutcome(
                    board=run.board.number,
                    cell=run.board.cell,
                    game_dir=os.path.relpath(d, self.plan.match_dir),
                    seed=run.board.seed,
                    report=report,
                    pgn=pgn,
                    restarts=_read_jsonl(run.board.restarts_log),
                    wall_s=run.wall_s,
                    conductor_exit=run.exit_code,
                    conductor_resumes=run.resumes,
                )
            )
        return out

    def write_outputs(self, wall_s: float) -> MatchSummary:
        outcomes = self.outcomes()
        counts = {
            p.name.removesuffix(REQUESTS_SUFFIX): _read_json(p) or {}
            for p in self.plan.logs.glob(f"*{REQUESTS_SUFFIX}")
        }
        summary = s.summarize(
            outcomes,
            replicas=self.plan.replicas,
            seed=self.plan.seed,
            wall_s=wall_s,
            pool_restarts=_read_jsonl(self.plan.logs / RESTARTS_FILE),
            requests=counts,
        )
        d = self.plan.match_dir
        (d / MATCH_JSON).write_text(json.dumps(json.loads(summary.to_json()), indent=1) + "\n")
        (d / MATCH_PGN).write_text(s.match_pgn(outcomes))
        (d / CROSSTABLE).write_text(s.crosstable_text(summary))
        return summary


def _recording_id(board: Board, fresh: str) -> str:
    """The id the board's recording was started with (a resumed game appends to it), or a
    fresh one."""
    try:
        return (board.game_dir / "recording_id").read_text().strip() or fresh
    except OSError:
        return fresh


def _stop(proc: subprocess.Popen[bytes] | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=STOP_WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return raw if isinstance(raw, dict) else None


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    try:
        return jsonl.objects(path.read_text(errors="replace"))
    except OSError:
        return []
