"""Render and step cost of the Staunton look beside the shapes set, in one run (prints; not a
test): a camera frame (World.render: scene update, render, gray conversion) at 250x250 gray
and 640x480 RGB, the Staunton look with its baked shadows, with MuJoCo's shadow maps at several
sizes, and without shadows; the cost of a frame that re-bakes the shadows; physics
steps/s idle and during a pick/place with each look. Targets (issue 21): 250x250 gray with
shadows <= 15 ms, 640x480 RGB <= 25 ms.

    MUJOCO_GL=egl .venv/bin/python bench/bench_render.py [--frames N]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from services.planner import examples
from services.sim import look as sim_look
from services.sim import model as sim_model
from services.sim.world import SimConfig, World

_MAP = dataclasses.replace(sim_look.STAUNTON_LOOK, shadow_mode="map")
LOOKS: dict[str, sim_look.SceneLook] = {
    "shapes (today)": sim_look.SceneLook(),
    "staunton, no shadows": dataclasses.replace(
        sim_look.STAUNTON_LOOK,
        lights=tuple(
            dataclasses.replace(light, shadows=False) for light in sim_look.STAUNTON_LOOK.lights
        ),
    ),
    "staunton, baked shadows": sim_look.STAUNTON_LOOK,
    "staunton, shadow map 512": dataclasses.replace(_MAP, shadow_size=512),
    "staunton, shadow map 1024": _MAP,
    "staunton, shadow map 2048": dataclasses.replace(_MAP, shadow_size=2048),
}


def bake_ms(frames: int) -> float:
    """Median cost of a frame right after a piece moved (the shadows baked and uploaded
    again), 250x250 gray."""
    world = World(SimConfig(look=sim_look.STAUNTON_LOOK))
    world.reset(examples.START)
    world.render()
    times = []
    for i in range(frames):
        world.teleport("whitepawn5", "e4" if i % 2 == 0 else "e2")
        t0 = time.perf_counter()
        world.render()
        times.append((time.perf_counter() - t0) * 1e3)
    world.close()
    return statistics.median(times)


def frame_ms(
    looks: dict[str, sim_look.SceneLook], width: int, height: int, rgb: bool, frames: int
) -> dict[str, tuple[float, float]]:
    """Median and p90 of World.render() of the start position per look, the looks' frames
    interleaved (one of each in turn) so that other work on the machine slows them alike."""
    cam = sim_model.CameraConfig(width_px=width, height_px=height, rgb=rgb)
    worlds = {name: World(SimConfig(camera=cam, look=look)) for name, look in looks.items()}
    times: dict[str, list[float]] = {name: [] for name in looks}
    for world in worlds.values():
        world.reset(examples.START)
        world.render()
    for _ in range(frames):
        for name, world in worlds.items():
            t0 = time.perf_counter()
            world.render()
            times[name].append((time.perf_counter() - t0) * 1e3)
    out = {}
    for name, world in worlds.items():
        world.close()
        ts = sorted(times[name])
        out[name] = (statistics.median(ts), ts[int(0.9 * (len(ts) - 1))])
    return out


def steps_per_s(look: sim_look.SceneLook) -> tuple[float, float]:
    """Physics steps/s idle (start position, settled) and during one pick/place."""
    world = World(SimConfig(look=look))
    world.reset(examples.START)
    world.step(100)
    n = 2000
    t0 = time.perf_counter()
    world.step(n)
    idle = n / (time.perf_counter() - t0)
    world.start_trajectory(examples.pick_place("w", "d2", "d4"))
    steps = 0
    t0 = time.perf_counter()
    while world.busy("w"):
        world.step()
        steps += 1
    moving = steps / (time.perf_counter() - t0)
    world.close()
    return idle, moving


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=40)
    args = p.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f} (2 cores; other work slows this)")
    # The shadow-map looks run on their own: interleaved with the others they slow them too.
    main_looks = {k: v for k, v in LOOKS.items() if "map" not in k}
    map_looks = {k: v for k, v in LOOKS.items() if "map" in k}
    gray = frame_ms(main_looks, 250, 250, False, args.frames)
    rgb = frame_ms(main_looks, 640, 480, True, args.frames)
    gray.update(frame_ms(map_looks, 250, 250, False, args.frames // 2))
    rgb.update(frame_ms(map_looks, 640, 480, True, args.frames // 2))
    for name in LOOKS:
        print(
            f"{name:26s} 250x250 gray: median {gray[name][0]:5.1f} ms p90 "
            f"{gray[name][1]:5.1f} ms   640x480 rgb: median {rgb[name][0]:5.1f} ms p90 "
            f"{rgb[name][1]:5.1f} ms"
        )
    print(
        f"staunton, baked: a frame after a piece moved (bake + upload): "
        f"{bake_ms(args.frames // 2):5.1f} ms"
    )
    dt = sim_model.TIMESTEP_S
    for name in ("shapes (today)", "staunton, baked shadows"):
        idle, moving = steps_per_s(LOOKS[name])
        print(
            f"{name:26s} steps/s idle {idle:7.0f} ({idle * dt:5.1f}x real time), during a "
            f"pick/place {moving:6.0f} ({moving * dt:5.1f}x)"
        )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
