"""Match throughput: plies per wall second for N boards sharing K replicas, and what saturates.

    .venv/bin/python bench/bench_match.py [--boards 1,2,4,8] [--replicas 1,2] [--plies 12]
                                          [--budget-s 840]

Each point is one `run_all.sh --boards N --replicas K` match of short seeded games (skill 3,
--movetime 0.05), printed as it finishes. The baseline, measured first in the same run, is
today's single game (`run_all.sh` without --boards). While a match runs, every process below it
is sampled once a second from /proc (utime + stime of /proc/<pid>/stat, resident memory of
/proc/<pid>/statm), so each point also prints the CPU seconds per kind of process (sim,
conductor, vision, planner, solver and its engine, recorder and its Rerun server, router,
supervisors) and the share of the machine's cores they used. Points past --budget-s are skipped
(and said so). The machine's load average before each point is printed: others' work counts.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from services.common.loopback import free_port

ROOT = Path(__file__).resolve().parent.parent
TICKS = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
KINDS = (
    "sim",
    "conductor",
    "vision",
    "planner",
    "solver",
    "engine",
    "recorder",
    "router",
    "supervision",
)


def kind_of(cmdline: list[str]) -> str:
    """Which part of the match a process is, from its command line ("" while a zombie)."""
    if not cmdline:
        return "exited"
    text = " ".join(cmdline)
    for service in ("sim", "conductor", "vision", "planner", "solver", "recorder", "router"):
        if f"services.{service}" in text:
            return service
    name = Path(cmdline[0]).name if cmdline else ""
    if name in ("stockfish", "toga2"):
        return "engine"
    if name == "rerun" or "rerun" in text:
        return "recorder"
    return "supervision"  # bash, the match runner, supervisors, guards


def snapshot() -> dict[int, tuple[int, list[str], float, int]]:
    """pid -> (ppid, cmdline, cpu seconds, resident bytes) of every process now."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
            rss = int(Path(f"/proc/{entry}/statm").read_text().split()[1]) * PAGE
        except (OSError, ValueError, IndexError):
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        cpu = (int(fields[11]) + int(fields[12])) / TICKS
        out[int(entry)] = (int(fields[1]), [c.decode(errors="replace") for c in cmd if c], cpu, rss)
    return out


def descendants(root: int, procs: dict[int, tuple[int, list[str], float, int]]) -> set[int]:
    children: dict[int, list[int]] = defaultdict(list)
    for pid, (ppid, *_rest) in procs.items():
        children[ppid].append(pid)
    found, todo = set(), [root]
    while todo:
        pid = todo.pop()
        for child in children.get(pid, []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def run_point(
    boards: int | None, replicas: int | None, plies: int, seed: int, timeout_s: float
) -> dict[str, object]:
    """One run_all.sh run, sampled; its plies, wall and CPU per kind."""
    work = Path(tempfile.mkdtemp(prefix="bench_match_"))
    args = [
        "bash",
        "deploy/run_all.sh",
        "--bus",
        f"tcp/127.0.0.1:{free_port()}",
        "--out",
        str(work / "out"),
        "--max-plies",
        str(plies),
        "--movetime",
        "0.05",
        "--skill-white",
        "3",
        "--skill-black",
        "3",
        "--seed",
        str(seed),
    ]
    if boards is not None:
        args += ["--boards", str(boards), "--replicas", str(replicas)]
    started = time.monotonic()
    proc = subprocess.Popen(
        args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    cpu: dict[int, tuple[str, float]] = {}
    peak_rss = 0
    while proc.poll() is None and time.monotonic() - started < timeout_s:
        procs = snapshot()
        mine = descendants(proc.pid, procs)
        peak_rss = max(peak_rss, sum(procs[p][3] for p in mine))
        for pid in mine:
            # Kind from the first sample: a zombie's command line is empty, its CPU time not.
            kind = cpu[pid][0] if pid in cpu else kind_of(procs[pid][1])
            cpu[pid] = (kind, procs[pid][2])
        time.sleep(1.0)
    if proc.poll() is None:
        proc.terminate()
    _, err = proc.communicate(timeout=120)
    wall = time.monotonic() - started
    dirs = [work / "out"] if boards is None else sorted((work / "out").glob("board*"))
    played = 0
    for d in dirs:
        with contextlib.suppress(OSError, ValueError, KeyError):
            played += len(json.loads((d / "report.json").read_text())["plies"])
    by_kind: dict[str, float] = defaultdict(float)
    for kind, seconds in cpu.values():
        by_kind[kind] += seconds
    return {
        "plies": played,
        "wall_s": wall,
        "cpu": dict(by_kind),
        "rss_mb": peak_rss / 2**20,
        "exit": proc.returncode,
        "err": err.strip().splitlines()[-1:] if proc.returncode else [],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--boards", default="1,2,4,8")
    p.add_argument("--replicas", default="1,2")
    p.add_argument("--plies", type=int, default=12)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--budget-s", type=float, default=840.0)
    args = p.parse_args()
    cores = os.cpu_count() or 1
    bench_started = time.monotonic()
    points: list[tuple[int | None, int | None]] = [(None, None)]
    points += [
        (n, k) for k in map(int, args.replicas.split(",")) for n in map(int, args.boards.split(","))
    ]
    print(f"{cores} cores; {args.plies} plies per game, skill 3, movetime 0.05 s", flush=True)
    print(
        f"{'run':<18} {'load':>5} {'plies':>5} {'wall s':>7} {'plies/s':>8} {'cpu %':>6} "
        f"{'RSS MB':>7}  CPU seconds by kind (largest first)",
        flush=True,
    )
    results = []
    for boards, replicas in points:
        name = "single game" if boards is None else f"N={boards} K={replicas}"
        spent = time.monotonic() - bench_started
        if spent > args.budget_s:
            print(f"{name:<18} skipped: past the budget ({spent:.0f} s)", flush=True)
            continue
        load = os.getloadavg()[0]
        r = run_point(boards, replicas, args.plies, args.seed, timeout_s=600)
        cpu: dict[str, float] = r["cpu"]  # type: ignore[assignment]
        wall = float(r["wall_s"])  # type: ignore[arg-type]
        total = sum(cpu.values())
        rate = int(r["plies"]) / wall  # type: ignore[call-overload]
        kinds = "  ".join(
            f"{k} {v:.0f}" for k, v in sorted(cpu.items(), key=lambda kv: -kv[1]) if v >= 0.5
        )
        results.append((name, boards, replicas, rate, total / (wall * cores), cpu))
        status = "" if r["exit"] == 0 else f"  EXIT {r['exit']} {r['err']}"
        print(
            f"{name:<18} {load:>5.2f} {r['plies']:>5} {wall:>7.1f} {rate:>8.2f} "
            f"{100 * total / (wall * cores):>5.0f}% {r['rss_mb']:>7.0f}  {kinds}{status}",
            flush=True,
        )
    if len(results) > 1:
        best = max(results, key=lambda r: r[3])
        base = results[0][3]
        print(
            f"\nbaseline (single game): {base:.2f} plies/s; best: {best[0]} at {best[3]:.2f} "
            f"plies/s ({best[3] / base:.1f}x)"
            if base
            else "",
            flush=True,
        )
        for k in sorted({r[2] for r in results if r[2] is not None}):
            row = [r for r in results if r[2] == k]
            gains = [f"N={r[1]} {r[3]:.2f}" for r in row]
            print(f"K={k}: " + ", ".join(gains), flush=True)
            for prev, cur in itertools.pairwise(row):
                if cur[3] < prev[3] * 1.15:
                    top = max(cur[5].items(), key=lambda kv: kv[1])
                    print(
                        f"  saturates at N={prev[1]}: N={cur[1]} gains under 15 % with the "
                        f"cores {100 * cur[4]:.0f}% busy; the largest CPU user is {top[0]} "
                        f"({100 * top[1] / sum(cur[5].values()):.0f}% of the match's CPU)",
                        flush=True,
                    )
                    break
    print(f"bench wall {time.monotonic() - bench_started:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
