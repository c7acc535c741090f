"""`python -m services.supervisor --spec FILE`: start services, restart the ones that die.

The spec is JSON: {"services": [{"name": "sim", "argv": ["python", "-m", ...],
"log": "logs/sim.log"}, ...], "max_restarts": 5}; a service with "stop_last": true is
stopped after all the others. A service that exits while the supervisor
runs is restarted with exponential backoff (0.5 s doubling, at most 8 s) up to max_restarts
times; each restart is printed as one line `supervisor: restarted <name> (exit <code>)` and
appended to `restarts.jsonl` next to the spec. SIGINT/SIGTERM stop every child (TERM, then
KILL after 10 s) and the supervisor exits 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any


@dataclass
class Child:
    """One supervised service."""

    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    next_start: float = 0.0
    backoff_s: float = 0.5
    stop_last: bool = False
    log_file: IO[bytes] | None = field(default=None, repr=False)

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_file = self.log_path.open("ab")
        self.proc = subprocess.Popen(self.argv, stdout=self.log_file, stderr=subprocess.STDOUT)


def backoff(previous_s: float) -> float:
    """Next restart delay: doubling, capped at 8 s."""
    return min(8.0, previous_s * 2.0)


def load_spec(path: Path) -> tuple[list[Child], int]:
    raw: dict[str, Any] = json.loads(path.read_text())
    children = [Child(s["name"], list(s["argv"]), Path(s["log"]),
                      stop_last=bool(s.get("stop_last", False))) for s in raw["services"]]
    return children, int(raw.get("max_restarts", 5))


def stop_all(children: list[Child]) -> None:
    """Stop every child: those marked `stop_last` (the recording sink) after the others have
    exited, so it receives what they flush on their way out."""
    _stop([c for c in children if not c.stop_last])
    _stop([c for c in children if c.stop_last])


def _stop(children: list[Child]) -> None:
    for c in children:
        if c.proc is not None and c.proc.poll() is None:
            c.proc.terminate()
    deadline = time.monotonic() + 10.0
    for c in children:
        if c.proc is None:
            continue
        try:
            c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.supervisor", description=__doc__)
    parser.add_argument("--spec", type=Path, required=True)
    args = parser.parse_args(argv)
    children, max_restarts = load_spec(args.spec)
    restarts_log = args.spec.with_name("restarts.jsonl")
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    for c in children:
        c.start()
    print(f"supervisor: started {', '.join(c.name for c in children)}", flush=True)
    while not stopping.wait(0.1):
        now = time.monotonic()
        for c in children:
            assert c.proc is not None
            code = c.proc.poll()
            if code is None:
                continue
            if c.restarts >= max_restarts:
                print(f"supervisor: {c.name} exited ({code}) and used up {max_restarts} "
                      "restarts; stopping everything", flush=True)
                stopping.set()
                break
            if c.next_start == 0.0:
                c.next_start = now + c.backoff_s
            elif now >= c.next_start:
                c.restarts += 1
                c.start()
                c.backoff_s = backoff(c.backoff_s)
                c.next_start = 0.0
                print(f"supervisor: restarted {c.name} (exit {code}, restart {c.restarts})",
                      flush=True)
                with restarts_log.open("a") as f:
                    f.write(json.dumps({"service": c.name, "exit": code,
                                        "wall_time": time.time()}) + "\n")
    stop_all(children)
    return 0


if __name__ == "__main__":
    sys.exit(main())
