"""`python -m services.supervisor --spec FILE`: start services, restart the ones that die.

The spec is JSON: {"services": [{"name": "sim", "argv": ["python", "-m", ...],
"log": "logs/sim.log"}, ...], "max_restarts": 5, "stable_s": 30}; a service with
"stop_last": true is stopped after all the others. A service that exits while the supervisor
runs is restarted with exponential backoff (0.5 s doubling, at most 8 s; back to 0.5 s after a
run of stable_s) up to max_restarts times; each restart is printed as one line
`supervisor: restarted <name> (exit <code>)` and appended to `restarts.jsonl` next to the spec.
When a service has used up its restarts the supervisor stops everything and exits 1.
SIGINT/SIGTERM stop every child (TERM, then KILL after 10 s) and the supervisor exits 0.

No service outlives the supervisor: each runs in its own process group (stopped as a group,
with whatever it started); when the supervisor dies, even by SIGKILL, the kernel sends each
service SIGTERM (Linux PR_SET_PDEATHSIG), and a guard process (services.supervisor.guard)
that sees its pipe from the supervisor close stops every group.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from services.common.process import die_with_parent
from services.supervisor.core import STABLE_S, RestartState

STOP_GRACE_S = 10.0


@dataclass
class Child:
    """One supervised service."""

    name: str
    argv: list[str]
    log_path: Path
    policy: RestartState
    proc: subprocess.Popen[bytes] | None = None
    stop_last: bool = False
    log_file: IO[bytes] | None = field(default=None, repr=False)

    def start(self, guard: IO[str] | None = None) -> None:
        """Start the service (its own process group), its log appended to; the previous
        run's log file is closed first. The group is reported to the guard."""
        self.close_log()
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_file = self.log_path.open("ab")
        self.proc = subprocess.Popen(
            self.argv,
            stdout=self.log_file,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            process_group=0,
            preexec_fn=die_with_parent(os.getpid()),
        )
        if guard is not None:
            guard.write(f"{self.proc.pid}\n")
            guard.flush()

    def close_log(self) -> None:
        if self.log_file is not None:
            self.log_file.close()
            self.log_file = None

    def signal_group(self, sig: int) -> None:
        """Send `sig` to the service's process group (the service and what it started)."""
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)


def load_spec(path: Path) -> list[Child]:
    raw: dict[str, Any] = json.loads(path.read_text())
    max_restarts = int(raw.get("max_restarts", 5))
    stable_s = float(raw.get("stable_s", STABLE_S))
    return [
        Child(
            s["name"],
            list(s["argv"]),
            Path(s["log"]),
            RestartState(max_restarts=max_restarts, stable_s=stable_s),
            stop_last=bool(s.get("stop_last", False)),
        )
        for s in raw["services"]
    ]


def stop_all(children: list[Child]) -> None:
    """Stop every child: those marked `stop_last` (the recording sink) after the others have
    exited, so it receives what they flush on their way out."""
    _stop([c for c in children if not c.stop_last])
    _stop([c for c in children if c.stop_last])


def _stop(children: list[Child]) -> None:
    """TERM every service's group, KILL what is left after STOP_GRACE_S, close the logs."""
    for c in children:
        if c.proc is not None and c.proc.poll() is None:
            c.signal_group(signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    for c in children:
        if c.proc is None:
            continue
        try:
            c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait()
        c.signal_group(signal.SIGKILL)  # anything the service left behind in its group
        c.close_log()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.supervisor", description=__doc__)
    parser.add_argument("--spec", type=Path, required=True)
    args = parser.parse_args(argv)
    children = load_spec(args.spec)
    restarts_log = args.spec.with_name("restarts.jsonl")
    # A plain flag, not a threading.Event: the handler runs in the main thread between two
    # bytecodes, and Event.set() there can deadlock on the lock Event.wait() holds.
    stop_signal: list[int] = []
    gave_up = False
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop_signal.append(signum))
    guard = subprocess.Popen(
        [sys.executable, "-m", "services.supervisor.guard"],
        stdin=subprocess.PIPE,
        text=True,
        process_group=0,
    )
    assert guard.stdin is not None
    for c in children:
        c.start(guard.stdin)
        c.policy.started(time.monotonic())
    print(f"supervisor: started {', '.join(c.name for c in children)}", flush=True)
    while not stop_signal and not gave_up:
        time.sleep(0.1)
        gave_up = _tend(children, guard.stdin, restarts_log, time.monotonic())
    stop_all(children)
    guard.stdin.close()
    guard.wait(timeout=30)
    return 1 if gave_up else 0


def _tend(children: list[Child], guard_stdin: IO[str], restarts_log: Path, now: float) -> bool:
    """Restart each exited child that is due (logged to `restarts_log`); True when one has
    used up its restarts (said on stdout): everything stops."""
    for c in children:
        assert c.proc is not None
        code = c.proc.poll()
        if code is None:
            continue
        if not c.policy.exited(now):
            print(
                f"supervisor: {c.name} exited ({code}) and used up "
                f"{c.policy.max_restarts} restarts; stopping everything",
                flush=True,
            )
            return True
        if c.policy.due(now):
            waited = c.policy.restarting(now)
            c.start(guard_stdin)
            print(
                f"supervisor: restarted {c.name} (exit {code}, restart {c.policy.restarts})",
                flush=True,
            )
            record = {
                "service": c.name,
                "exit": code,
                "backoff_s": waited,
                "wall_time": time.time(),
            }
            with restarts_log.open("a") as f:
                f.write(json.dumps(record) + "\n")
    return False


if __name__ == "__main__":
    sys.exit(main())
