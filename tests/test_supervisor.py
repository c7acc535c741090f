"""The supervisor on real processes: it gives up with a non-zero exit, starts its backoff over
after a stable run, keeps one log file open per service, and leaves no service behind even
when it is killed with SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from services.supervisor.core import RestartState
from tests.conftest import ROOT, free_port


def test_policy_doubles_the_backoff_resets_it_after_a_stable_run_and_gives_up() -> None:
    state = RestartState(max_restarts=4, stable_s=10.0)
    state.started(0.0)
    waits = []
    now = 0.0
    for ran_s in (1.0, 1.0, 1.0, 20.0):
        now += ran_s
        assert state.exited(now)
        assert not state.due(now) and state.due(now + state.backoff_s)
        now += state.backoff_s
        waits.append(state.restarting(now))
    assert waits == [0.5, 1.0, 2.0, 0.5]  # the 20 s run was stable
    assert not state.exited(now + 1.0)  # four restarts used up


def _spec(tmp_path: Path, services: dict[str, list[str]], **extra: object) -> Path:
    spec = tmp_path / "supervisor.json"
    spec.write_text(
        json.dumps(
            {
                "services": [
                    {"name": name, "argv": argv, "log": str(tmp_path / f"{name}.log")}
                    for name, argv in services.items()
                ],
                **extra,
            }
        )
    )
    return spec


def _supervise(spec: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "services.supervisor", "--spec", str(spec)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"


def test_gives_up_non_zero_and_closes_each_old_log(tmp_path: Path) -> None:
    crash = [sys.executable, "-c", "print('up', flush=True); raise SystemExit(3)"]
    spec = _spec(tmp_path, {"crasher": crash}, max_restarts=3, stable_s=60)
    sup = _supervise(spec)
    log = str(tmp_path / "crasher.log")
    open_logs: list[int] = []
    deadline = time.monotonic() + 60
    while sup.poll() is None and time.monotonic() < deadline:
        try:
            fds = os.listdir(f"/proc/{sup.pid}/fd")
            open_logs.append(sum(os.readlink(f"/proc/{sup.pid}/fd/{fd}") == log for fd in fds))
        except (FileNotFoundError, ProcessLookupError):
            pass
        time.sleep(0.02)
    out = sup.communicate(timeout=30)[0]
    assert sup.returncode == 1, out
    assert "crasher exited (3) and used up 3 restarts" in out
    rows = [json.loads(line) for line in (tmp_path / "restarts.jsonl").read_text().splitlines()]
    assert [r["backoff_s"] for r in rows] == [0.5, 1.0, 2.0]
    assert (tmp_path / "crasher.log").read_text().count("up") == 4
    assert open_logs and max(open_logs) == 1  # old log files are closed on restart


def test_stable_runs_start_the_backoff_over(tmp_path: Path) -> None:
    steady = [sys.executable, "-c", "import time; time.sleep(0.3); raise SystemExit(1)"]
    spec = _spec(tmp_path, {"steady": steady}, max_restarts=3, stable_s=0.2)
    sup = _supervise(spec)
    out = sup.communicate(timeout=60)[0]
    assert sup.returncode == 1, out
    rows = [json.loads(line) for line in (tmp_path / "restarts.jsonl").read_text().splitlines()]
    assert [r["backoff_s"] for r in rows] == [0.5, 0.5, 0.5]


def test_no_service_outlives_a_killed_supervisor(tmp_path: Path) -> None:
    # A real router, and a service that starts a child of its own, which nothing tells to
    # stop: it must go with its service's process group. The guard must go too.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    spawner = [
        sys.executable,
        "-c",
        "import subprocess, sys, time; "
        "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)']); "
        "time.sleep(600)",
    ]
    spec = _spec(
        tmp_path,
        {
            "router": [sys.executable, "-m", "services.router", "--listen", endpoint],
            "spawner": spawner,
        },
    )
    sup = _supervise(spec)
    deadline = time.monotonic() + 60
    pids: list[int] = []
    while time.monotonic() < deadline and len(pids) < 4:  # guard, router, spawner, its child
        children = subprocess.run(
            ["pgrep", "-P", str(sup.pid)], capture_output=True, text=True
        ).stdout.split()
        grand = [
            p
            for c in children
            for p in subprocess.run(
                ["pgrep", "-P", c], capture_output=True, text=True
            ).stdout.split()
        ]
        pids = [int(p) for p in children + grand]
        time.sleep(0.1)
    assert len(pids) == 4, pids
    sup.send_signal(signal.SIGKILL)
    sup.wait(timeout=10)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids), [p for p in pids if _alive(p)]
