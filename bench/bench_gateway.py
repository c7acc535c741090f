"""Gateway figures (prints; not a test), in one run against one sim:

1. latency: round trip of `r` and `i` over UDP through the inbound gateway vs the same
   requests (ROBOT_READY, ROBOT_IMAGE) straight over the Zenoh bus, p50 and p99;
2. motion fidelity: a quiet move, a capture and a castling (the planner's own plans) driven
   through the hardware gateway over UDP per dialect (tagged: timed plans; paper: Table 3
   `a`/`m` streams) into the sim running at wall-clock speed, against the same trajectory
   sent straight to the sim over the bus (the baseline): planned vs executed motion time, the
   executed path's largest distance from the planned path (arm states at 20 Hz), the magnet
   switch times and the fastest tip speed while carrying;
3. the trajectory subsampling of the paper dialect.

    MUJOCO_GL=egl .venv/bin/python bench/bench_gateway.py [--n 300] [--skip-motion]

Starts its own routers, sim, inbound gateways and hardware gateways on free loopback ports and
stops them.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from schemas import keys  # noqa: E402
from schemas.messages import (  # noqa: E402
    ArmState,
    ArmTrajectory,
    Empty,
    MoveToPointCommand,
    ResetCommand,
)
from services.common import bus  # noqa: E402
from services.gateway import protocol as proto  # noqa: E402
from services.gateway.subsample import TOLERANCE_M, max_deviation_m, subsample  # noqa: E402


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _figures(name: str, samples: list[float]) -> None:
    ms = sorted(s * 1e3 for s in samples)
    p99 = ms[min(len(ms) - 1, round(0.99 * (len(ms) - 1)))]
    print(f"  {name:22s} p50 {statistics.median(ms):7.2f} ms   p99 {p99:7.2f} ms   (n={len(ms)})")


def _time(fn: Callable[[], object], n: int) -> list[float]:
    for _ in range(5):
        fn()  # warm-up
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _path_deviation_m(plan: ArmTrajectory, xyz: np.ndarray) -> float:
    """Largest distance of an executed point from the planned polyline."""
    pts = np.array([(p.x_m, p.y_m, p.z_m) for p in plan.points])
    a, b = pts[:-1], pts[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    worst = 0.0
    for q in xyz:
        s = np.clip(np.einsum("ij,ij->i", q - a, ab) / length2, 0.0, 1.0)
        worst = max(worst, float(np.min(np.linalg.norm(q - (a + s[:, None] * ab), axis=1))))
    return worst


class _States:
    """Arm states of one arm on the robot's bus, with their sim stamps."""

    def __init__(self, session: Any, arm: str):
        self.arm = arm
        self.rows: list[tuple[float, float, float, float, bool]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.build(keys.Routes.ARM_STATE, arm=arm), self._on)

    def _on(self, sample: Any) -> None:
        st = ArmState.from_json(sample.payload.to_bytes())
        with self.lock:
            self.rows.append((st.stamp_s, st.x_m, st.y_m, st.z_m, st.magnet_on))

    def take(self) -> np.ndarray:
        with self.lock:
            rows, self.rows = self.rows, []
        return np.array([(t, x, y, z, float(m)) for t, x, y, z, m in rows]).reshape(-1, 5)


def _motion_row(name: str, plan: ArmTrajectory, wall_s: float, rows: np.ndarray) -> None:
    moving = rows[rows[:, 0] >= rows[0, 0]] if len(rows) else rows
    dev = _path_deviation_m(plan, moving[:, 1:4]) if len(moving) else float("nan")
    planned = plan.points[-1].t_s
    t0 = moving[0, 0] if len(moving) else 0.0
    switches = [
        f"{moving[i, 0] - t0:.2f}"
        for i in range(1, len(moving))
        if moving[i, 4] != moving[i - 1, 4]
    ]
    carry = moving[:-1, 4] > 0.5
    v = (
        (
            np.linalg.norm(np.diff(moving[:, 1:4], axis=0), axis=1)
            / np.maximum(np.diff(moving[:, 0]), 1e-9)
        )
        if len(moving) > 1
        else np.zeros(0)
    )
    vmax = float(np.max(v[carry])) if carry.any() else 0.0
    print(
        f"  {name:18s} planned {planned:6.2f} s  executed {wall_s:6.2f} s "
        f"({(wall_s / planned - 1) * 100:+5.1f} %)  path dev {dev * 1e3:5.2f} mm  "
        f"magnet at {' '.join(switches) or '-'} s  carry v_max {vmax:.3f} m/s"
    )


def _spawn(py: str, module: str, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [py, "-m", module, *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def motion_fidelity(py: str) -> None:
    """Section 2 of the docstring."""
    from services.planner import examples

    robot_bus = f"tcp/127.0.0.1:{_free(socket.SOCK_STREAM)}"
    ctl_bus = f"tcp/127.0.0.1:{_free(socket.SOCK_STREAM)}"
    ports = {d: _free(socket.SOCK_DGRAM) for d in ("tagged", "paper")}
    procs = [_spawn(py, "services.router", "--listen", e) for e in (robot_bus, ctl_bus)]
    cases = {"quiet move": "quiet", "capture": "capture", "castling": "castle_w_king"}
    plans = {label: examples.planned(case) for label, case in cases.items()}
    try:
        procs.append(_spawn(py, "services.planner", "--bus", robot_bus))  # times the `a` moves
        procs.append(_spawn(py, "services.sim", "--bus", robot_bus, "--realtime", "1"))
        for d, port in ports.items():
            procs.append(
                _spawn(
                    py,
                    "services.gateway",
                    "--bus",
                    robot_bus,
                    "inbound",
                    "--udp-listen",
                    f"127.0.0.1:{port}",
                    "--dialect",
                    d,
                )
            )
        with (
            bus.client_session(bus.BusOptions(connect=(robot_bus,))) as rs,
            bus.client_session(bus.BusOptions(connect=(ctl_bus,))) as cs,
        ):
            bus.wait_for_services(rs, "cell0", ["planner", "sim", "gateway-inbound"], timeout_s=60)
            print(
                "motion over UDP: sim at wall-clock speed; executed = wall time of the "
                "trajectory request"
            )
            for how in ("bus (baseline)", "tagged", "paper"):
                hw = None
                session = rs
                if how != "bus (baseline)":
                    hw = _spawn(
                        py,
                        "services.gateway",
                        "--bus",
                        ctl_bus,
                        "hardware",
                        "--robot",
                        f"udp://127.0.0.1:{ports[how]}?dialect={how}",
                        "--local-port",
                        "0",
                        "--settle-s",
                        "0.02",
                    )
                    bus.wait_for_services(cs, "cell0", ["gateway-hardware"], timeout_s=60)
                    session = cs
                print(f" {how}")
                try:
                    for label, plan in plans.items():
                        bus.request(
                            rs,
                            keys.build(keys.Routes.ROBOT_RESET),
                            ResetCommand(fen=examples.CASES[cases[label]].fen),
                            keys.Routes.ROBOT_RESET.value.reply,
                            timeout_s=60,
                        )
                        traj = plan.trajectory
                        first = traj.points[0]
                        bus.request(
                            session,
                            keys.build(keys.Routes.ARM_MOVE_TO, arm=traj.arm),
                            MoveToPointCommand(
                                arm=traj.arm, x_m=first.x_m, y_m=first.y_m, z_m=first.z_m
                            ),
                            keys.Routes.ARM_MOVE_TO.value.reply,
                            timeout_s=60,
                        )
                        states = _States(rs, traj.arm)
                        time.sleep(0.2)
                        states.take()
                        t0 = time.perf_counter()
                        bus.request(
                            session,
                            keys.build(keys.Routes.ARM_TRAJECTORY, arm=traj.arm),
                            traj,
                            keys.Routes.ARM_TRAJECTORY.value.reply,
                            timeout_s=120,
                        )
                        wall = time.perf_counter() - t0
                        time.sleep(0.1)
                        states.sub.undeclare()
                        _motion_row(label, traj, wall, states.take())
                finally:
                    if hw is not None:
                        hw.terminate()
                        hw.wait(timeout=30)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(timeout=15)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=300, help="requests per figure")
    parser.add_argument("--skip-motion", action="store_true", help="skip section 2")
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{_free(socket.SOCK_STREAM)}"
    udp_port = _free(socket.SOCK_DGRAM)
    py = sys.executable
    if not args.skip_motion:
        motion_fidelity(py)
    procs = [
        subprocess.Popen(
            [py, "-m", "services.router", "--listen", endpoint], cwd=ROOT, stdout=subprocess.DEVNULL
        )
    ]
    try:
        procs.append(
            subprocess.Popen(
                [py, "-m", "services.sim", "--bus", endpoint],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        procs.append(
            subprocess.Popen(
                [
                    py,
                    "-m",
                    "services.gateway",
                    "--bus",
                    endpoint,
                    "inbound",
                    "--udp-listen",
                    f"127.0.0.1:{udp_port}",
                ],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        with bus.client_session(bus.BusOptions(connect=(endpoint,))) as session:
            bus.wait_for_services(session, "cell0", ["sim", "gateway-inbound"], timeout_s=60)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(("127.0.0.1", 0))
            sock.settimeout(5.0)
            target = ("127.0.0.1", udp_port)

            def udp(cmd: bytes, size: int | None = None) -> Callable[[], object]:
                def run() -> object:
                    sock.sendto(cmd, target)
                    data = sock.recvfrom(70000)[0]
                    assert size is None or len(data) == size, data[:80]
                    return data

                return run

            def zenoh_get(route: keys.Routes) -> Callable[[], object]:
                key = keys.build(route)
                return lambda: bus.request(session, key, Empty(), route.value.reply, timeout_s=5.0)

            print(f"gateway round trips, loopback, one run, sim + gateway on {endpoint}")
            _figures("r  over UDP", _time(udp(b"r", 5), args.n))
            _figures("ready over Zenoh", _time(zenoh_get(keys.Routes.ROBOT_READY), args.n))
            _figures("i  over UDP (62.5 kB)", _time(udp(b"i", proto.IMAGE_BYTES), args.n))
            _figures("image over Zenoh", _time(zenoh_get(keys.Routes.ROBOT_IMAGE), args.n))
            _figures("bad datagram (err)", _time(udp(b"a,w,nan,0,0"), args.n))
            sock.close()
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            p.wait(timeout=15)

    from services.planner import examples

    cases = {"point-to-point pick/place": examples.pick_place("w", "e2", "e4")}
    for name in ("quiet", "capture", "castle_w_king", "promotion"):
        cases[f"planner {name}"] = examples.planned(name).trajectory
    print(f"trajectory -> `a`/`m` stream ({TOLERANCE_M * 1e3:.0f} mm tolerance; baseline 2 mm)")
    for name, traj in cases.items():
        t0 = time.perf_counter()
        steps = subsample(traj)
        ms = (time.perf_counter() - t0) * 1e3
        fine = subsample(traj, tolerance_m=0.002)
        print(
            f"  {name:22s} {len(traj.points):5d} samples -> {len(steps):3d} commands in "
            f"{ms:5.1f} ms, max deviation {max_deviation_m(traj, steps) * 1e3:.2f} mm "
            f"(2 mm: {len(fine):3d} commands)"
        )


if __name__ == "__main__":
    main()
