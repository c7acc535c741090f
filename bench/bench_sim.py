"""Sim speed figures (prints; not a test): physics steps/s and real-time factor with all 32
pieces on the board (plus the 20 reserve pieces), idle, while one arm makes a pick/place and
while both do; each with MuJoCo's sleeping islands on (the default) and off (the old
behaviour, the baseline), in the same run; render cost at 250x250 gray and 640x480 RGB.

    MUJOCO_GL=egl .venv/bin/python bench/bench_sim.py
"""

from __future__ import annotations

import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from services.planner import examples
from services.sim import model as sim_model
from services.sim.world import SimConfig, World

START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"


def _pick_place(world: World, arm: str, src: str, dst: str) -> None:
    world.start_trajectory(examples.pick_place(arm, src, dst))  # type: ignore[arg-type]


def bench_physics(sleep: bool) -> None:
    world = World(SimConfig(sleep=sleep))
    world.reset(START_FEN)
    dt = world.model.opt.timestep
    label = "sleeping on " if sleep else "sleeping off"
    world.step(100)  # let the pieces settle (and, with sleeping on, fall asleep)
    n = 2000
    t0 = time.perf_counter()
    world.step(n)
    wall = time.perf_counter() - t0
    print(
        f"{label} idle:             {n / wall:6.0f} steps/s  real-time factor {n * dt / wall:6.1f}x"
    )
    for arms in (("w",), ("w", "b")):
        moves = {"w": ("e2", "e4"), "b": ("e7", "e5")} if len(arms) == 2 else {"w": ("d2", "d4")}
        for arm in arms:
            _pick_place(world, arm, *moves[arm])
        steps = 0
        t0 = time.perf_counter()
        while world.busy("w") or world.busy("b"):
            world.step()
            steps += 1
        wall = time.perf_counter() - t0
        what = "one arm moving: " if len(arms) == 1 else "both arms moving:"
        print(
            f"{label} {what} {steps / wall:6.0f} steps/s  real-time factor "
            f"{steps * dt / wall:6.1f}x ({steps * dt:.2f} s sim, {wall:.2f} s wall)"
        )
    world.close()


def bench_render(width: int, height: int, rgb: bool) -> None:
    cam = sim_model.CameraConfig(width_px=width, height_px=height, rgb=rgb)
    world = World(SimConfig(camera=cam))
    world.reset(START_FEN)
    world.render()
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        world.render()
        times.append((time.perf_counter() - t0) * 1e3)
    kind = "rgb" if rgb else "gray"
    print(
        f"render {width}x{height} {kind}: median {statistics.median(times):5.1f} ms, "
        f"p90 {sorted(times)[44]:5.1f} ms"
    )
    world.close()


if __name__ == "__main__":
    print(f"load average before: {os.getloadavg()[0]:.2f} (2 cores; other work slows this)")
    bench_physics(sleep=False)
    bench_physics(sleep=True)
    bench_render(250, 250, False)
    bench_render(640, 480, False)
    bench_render(640, 480, True)
