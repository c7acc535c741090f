"""`python -m services.sim`: the MuJoCo robot cell on the bus (liveliness name "sim")."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import os
import sys
from typing import cast

from services.common import bus, recording
from services.common.cell import Cell, add_cell_argument, cell_from_args
from services.sim.model import CameraConfig
from services.sim.monitor import MonitorConfig

START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"


def _triple(text: str) -> tuple[float, float, float]:
    parts = [float(p) for p in text.split(",")]
    if len(parts) != 3 or not all(math.isfinite(p) for p in parts):
        raise argparse.ArgumentTypeError(f"{text!r}: want three numbers a,b,c")
    return (parts[0], parts[1], parts[2])


def parse_args(argv: list[str] | None = None) -> tuple[argparse.Namespace, Cell]:
    """The CLI and the cell it names."""
    p = argparse.ArgumentParser(prog="python -m services.sim", description=__doc__)
    bus.add_bus_arguments(p)
    add_cell_argument(p)
    p.add_argument(
        "--realtime",
        type=float,
        default=0.0,
        help="sim speed: 0 = as fast as possible (default), 1 = wall clock",
    )
    p.add_argument("--seed", type=int, default=0, help="seeds camera noise and lighting")
    _add_camera_arguments(p)
    p.add_argument("--start-fen", default=START_FEN, help="position set up at start")
    _add_monitor_arguments(p)
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    _check_numbers(p, args)
    return args, cell_from_args(p, args)


def _add_camera_arguments(p: argparse.ArgumentParser) -> None:
    """The camera's image, its noise and lighting, and its pose error."""
    p.add_argument(
        "--camera-width",
        type=int,
        default=None,
        help="image columns (default: the cell's camera.width_px)",
    )
    p.add_argument(
        "--camera-height",
        type=int,
        default=None,
        help="image rows (default: the cell's camera.height_px)",
    )
    p.add_argument("--rgb", action="store_true", help="rgb8 images whatever the cell says")
    p.add_argument(
        "--noise-std",
        type=float,
        default=None,
        help="Gaussian sensor noise, gray levels (default: the cell's camera.noise_std; 0 = off)",
    )
    p.add_argument(
        "--lighting-jitter",
        type=float,
        default=None,
        help="per-frame relative light change (0.1 = +-10%%; default: the cell's "
        "camera.light_jitter; 0 = off)",
    )
    p.add_argument(
        "--camera-offset-mm",
        type=_triple,
        default=(0.0, 0.0, 0.0),
        help="camera position error x,y,z in mm",
    )
    p.add_argument(
        "--camera-offset-deg",
        type=_triple,
        default=(0.0, 0.0, 0.0),
        help="camera orientation error roll,pitch,yaw in degrees",
    )


def _add_monitor_arguments(p: argparse.ArgumentParser) -> None:
    """The workspace monitor: on or off, its depth stream, how it halts or slows the arms."""
    p.add_argument(
        "--safety-monitor",
        choices=("on", "off"),
        default="off",
        help="the workspace monitor at start (default off; a conductor switches it "
        "for its game over sim/safety: on when a side is human or intrusions "
        "are simulated)",
    )
    p.add_argument(
        "--monitor-hz",
        type=float,
        default=MonitorConfig.frame_hz,
        help="monitor frames per second of sim time while an arm moves (default %(default)s)",
    )
    p.add_argument(
        "--monitor-size",
        type=int,
        default=None,
        help="the monitor's depth stream, pixels a side (default: the cell's [monitor] size, "
        "128x128 for the paper cell)",
    )
    p.add_argument(
        "--hold-timeout",
        type=float,
        default=MonitorConfig.hold_timeout_s,
        help="sim seconds an intrusion may last before the motion is refused "
        "`workspace_occupied` (default %(default)s)",
    )
    p.add_argument(
        "--separation",
        choices=("on", "off"),
        default="on",
        help="speed and separation monitoring: a hand seen beyond the protective "
        "separation of the moving arms' path slows them instead of halting "
        "them (default on; off: every sighting halts)",
    )


def _check_numbers(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse (exit 2, naming the flag) a number out of its range."""
    if args.realtime < 0 or not math.isfinite(args.realtime):
        p.error("--realtime must be >= 0")
    for flag, positive in (
        ("--monitor-hz", args.monitor_hz),
        ("--monitor-size", 1 if args.monitor_size is None else args.monitor_size),
        ("--hold-timeout", args.hold_timeout),
    ):
        if not (positive > 0 and math.isfinite(positive)):
            p.error(f"{flag} must be a finite number > 0, got {positive}")
    for flag, value in (
        ("--noise-std", args.noise_std),
        ("--lighting-jitter", args.lighting_jitter),
    ):
        if value is not None and (value < 0 or not math.isfinite(value)):
            p.error(f"{flag} must be a finite number >= 0, got {value}")


def camera_from_args(args: argparse.Namespace, cell: Cell) -> CameraConfig:
    """The cell's camera with the flags that override it."""
    cam = CameraConfig.from_cell(cell.camera)
    return dataclasses.replace(
        cam,
        width_px=cam.width_px if args.camera_width is None else args.camera_width,
        height_px=cam.height_px if args.camera_height is None else args.camera_height,
        rgb=cam.rgb or args.rgb,
        noise_std=cam.noise_std if args.noise_std is None else args.noise_std,
        lighting_jitter=(
            cam.lighting_jitter if args.lighting_jitter is None else args.lighting_jitter
        ),
        offset_xyz_m=_scaled(args.camera_offset_mm, 1e-3),
        offset_rpy_rad=_scaled(args.camera_offset_deg, math.pi / 180),
    )


def _scaled(v: tuple[float, float, float], k: float) -> tuple[float, float, float]:
    return (v[0] * k, v[1] * k, v[2] * k)


def main(argv: list[str] | None = None) -> int:
    """Run the sim service until SIGINT/SIGTERM."""
    args, cell = parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s sim %(levelname)s %(message)s")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from services.common.refusal import Refused
    from services.sim import adapter as sim_adapter
    from services.sim.safety import WorkspaceSafety
    from services.sim.world import SimConfig, World

    world = World(
        SimConfig(
            cell=cell, camera=camera_from_args(args, cell), seed=args.seed, release_scatter_mm=None
        )
    )
    try:
        world.reset(args.start_fen)
    except Refused as exc:
        print(f"sim: --start-fen: {exc.message}", file=sys.stderr)
        return 2
    rerun_on = recording.init_recording("sim")
    with bus.Service("sim", bus.options_from_args(args)) as service:
        monitor = MonitorConfig(
            frame_hz=args.monitor_hz,
            width_px=args.monitor_size,
            height_px=args.monitor_size,
            hold_timeout_s=args.hold_timeout,
            separation=args.separation == "on",
        )
        safety = WorkspaceSafety(
            world, monitor, monitor_on=args.safety_monitor == "on", seed=args.seed
        )
        adapter = sim_adapter.serve(
            world, service, realtime=args.realtime, rerun_enabled=rerun_on, safety=safety
        )
        logging.getLogger("chessbot.sim").info(
            "sim ready on cell %s (cell file %s)", service.cell, cell.path or "paper, built in"
        )
        sim = cast(sim_adapter.SimRobot, adapter.robot)

        def tick() -> None:
            adapter.tick()
            sim.idle()

        service.run(tick=tick, tick_period_s=0.1)
    safety.close()
    world.close()
    if rerun_on:
        recording.close_recording()
    return 0


if __name__ == "__main__":
    sys.exit(main())
