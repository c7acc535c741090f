"""Gateway latency figures (prints; not a test): round trip of `r` and `i` over UDP through the
inbound gateway vs the same requests (ROBOT_READY, ROBOT_IMAGE) straight over the Zenoh bus,
p50 and p99, in one run against one sim. Also the trajectory subsampling of a pick/place.

    MUJOCO_GL=egl .venv/bin/python bench/bench_gateway.py [--n 300]

Starts its own router, sim and inbound gateway on free loopback ports and stops them.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from schemas import keys  # noqa: E402
from schemas.messages import Empty  # noqa: E402
from services.common import bus  # noqa: E402
from services.common import geometry as g  # noqa: E402
from services.gateway import protocol as proto  # noqa: E402
from services.gateway.subsample import max_deviation_m, subsample  # noqa: E402
from services.sim import motion  # noqa: E402


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _figures(name: str, samples: list[float]) -> None:
    ms = sorted(s * 1e3 for s in samples)
    p99 = ms[min(len(ms) - 1, round(0.99 * (len(ms) - 1)))]
    print(f"  {name:22s} p50 {statistics.median(ms):7.2f} ms   p99 {p99:7.2f} ms   "
          f"(n={len(ms)})")


def _time(fn: Callable[[], object], n: int) -> list[float]:
    for _ in range(5):
        fn()  # warm-up
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=300, help="requests per figure")
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{_free(socket.SOCK_STREAM)}"
    udp_port = _free(socket.SOCK_DGRAM)
    py = sys.executable
    procs = [subprocess.Popen([py, "-m", "services.router", "--listen", endpoint], cwd=ROOT,
                              stdout=subprocess.DEVNULL)]
    try:
        procs.append(subprocess.Popen([py, "-m", "services.sim", "--bus", endpoint], cwd=ROOT,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen([py, "-m", "services.gateway", "--bus", endpoint,
                                       "inbound", "--udp-listen", f"127.0.0.1:{udp_port}"],
                                      cwd=ROOT, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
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
                return lambda: bus.request(session, key, Empty(), route.value.reply,
                                           timeout_s=5.0)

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

    spec = g.ARMS["w"]
    trajectories = {"sim pick/place": motion.pick_place_trajectory(
        "w", spec.rest_xyz_m, g.square_center("e2"), g.PIECES["pawn"].height_m,
        g.square_center("e4"))}
    for name in ("quiet", "capture", "castle_w_king", "promotion"):
        trajectories[f"planner {name}"] = examples.planned(name).trajectory
    print("trajectory -> `a`/`m` stream (2 mm tolerance)")
    for name, traj in trajectories.items():
        t0 = time.perf_counter()
        steps = subsample(traj)
        ms = (time.perf_counter() - t0) * 1e3
        print(f"  {name:22s} {len(traj.points):5d} samples -> {len(steps):3d} commands in "
              f"{ms:5.1f} ms, max deviation {max_deviation_m(traj, steps) * 1e3:.2f} mm")


if __name__ == "__main__":
    main()
