"""Sim speed figures (prints; not a test): physics steps/s and real-time factor with both arms
and 32 pieces on the board (plus the 20 reserve pieces), idle and while both arms move; render
cost at 250x250 gray and 640x480 RGB.

    MUJOCO_GL=egl .venv/bin/python bench/bench_sim.py
"""

from __future__ import annotations

import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from services.common import geometry as g
from services.sim import model as sim_model
from services.sim import motion
from services.sim.world import SimConfig, World

START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"


def bench_physics() -> None:
    world = World()
    world.reset(START_FEN)
    n = 2000
    t0 = time.perf_counter()
    world.step(n)
    wall = time.perf_counter() - t0
    dt = world.model.opt.timestep
    print(f"idle:   {n / wall:8.0f} steps/s  real-time factor {n * dt / wall:6.1f}x")
    for arm, src, dst in (("w", "e2", "e4"), ("b", "e7", "e5")):
        h = g.PIECES["pawn"].height_m
        world.start_trajectory(motion.pick_place_trajectory(
            arm, world.tip_xyz(arm), g.square_center(src), h, g.square_center(dst)))
    steps = 0
    t0 = time.perf_counter()
    while world.busy("w") or world.busy("b"):
        world.step()
        steps += 1
    wall = time.perf_counter() - t0
    print(f"moving: {steps / wall:8.0f} steps/s  real-time factor {steps * dt / wall:6.1f}x "
          f"(both arms pick/place, {steps * dt:.2f} s sim)")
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
    print(f"render {width}x{height} {kind}: median {statistics.median(times):5.1f} ms, "
          f"p90 {sorted(times)[44]:5.1f} ms")
    world.close()


if __name__ == "__main__":
    bench_physics()
    bench_render(250, 250, False)
    bench_render(640, 480, False)
    bench_render(640, 480, True)
