"""`python -m services.planner`: pick/place trajectories for chess moves on the bus."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from services.common import bus
from services.common.cell import PAPER_CELL, Cell, add_cell_argument, cell_from_args
from services.common.recording import close_recording, init_recording
from services.planner.adapter import SERVICE_NAME, PlannerService
from services.planner.config import MotionLimits, PlannerConfig, cell_limits, check_slip


def config_from_args(args: argparse.Namespace, cell: Cell = PAPER_CELL) -> PlannerConfig:
    """PlannerConfig for a cell from the flags of add_config_arguments (a limit flag left out:
    the cell's arms' limit)."""
    free, carrying = cell_limits(cell.geometry)

    def pick(flag: float | None, value: float) -> float:
        return value if flag is None else flag

    return PlannerConfig(
        geometry=cell.geometry,
        free=MotionLimits(
            max_velocity_m_s=pick(args.vmax, free.max_velocity_m_s),
            max_acceleration_m_s2=pick(args.amax, free.max_acceleration_m_s2),
            max_jerk_m_s3=pick(args.jmax, free.max_jerk_m_s3),
        ),
        carrying=MotionLimits(
            max_velocity_m_s=pick(args.carry_vmax, carrying.max_velocity_m_s),
            max_acceleration_m_s2=pick(args.carry_amax, carrying.max_acceleration_m_s2),
            max_jerk_m_s3=pick(args.carry_jmax, carrying.max_jerk_m_s3),
        ),
        clearance_m=args.clearance,
        pre_grip_dwell_s=args.pre_grip_dwell,
        pre_release_dwell_s=args.pre_release_dwell,
        post_switch_dwell_s=args.post_switch_dwell,
        sample_period_s=1.0 / args.sample_rate,
        pass_through=not args.stop_at_every_point,
    )


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Limits and margins (defaults: the cell's arms' limits, PlannerConfig)."""
    d = PlannerConfig()
    g = parser.add_argument_group("motion (limits default to the cell file's [arms])")
    g.add_argument("--vmax", type=float, default=None, help="m/s per axis")
    g.add_argument("--amax", type=float, default=None, help="m/s^2")
    g.add_argument("--jmax", type=float, default=None, help="m/s^3")
    g.add_argument("--carry-vmax", type=float, default=None)
    g.add_argument("--carry-amax", type=float, default=None)
    g.add_argument("--carry-jmax", type=float, default=None)
    g.add_argument(
        "--clearance",
        type=float,
        default=d.clearance_m,
        help="m between the carried piece and every other piece top",
    )
    g.add_argument(
        "--pre-grip-dwell",
        type=float,
        default=d.pre_grip_dwell_s,
        help="s at rest on a piece before the magnet switches on",
    )
    g.add_argument(
        "--pre-release-dwell",
        type=float,
        default=d.pre_release_dwell_s,
        help="s at rest before the magnet lets go",
    )
    g.add_argument(
        "--post-switch-dwell",
        type=float,
        default=d.post_switch_dwell_s,
        help="s at rest after a switch (a real magnet's pull-in or release time)",
    )
    g.add_argument("--sample-rate", type=float, default=1.0 / d.sample_period_s, help="Hz")
    g.add_argument(
        "--stop-at-every-point",
        action="store_true",
        help="no pass-through velocities (slower; for comparison)",
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.planner", description=__doc__)
    bus.add_bus_arguments(parser)
    bus.add_replica_argument(parser)
    add_cell_argument(parser)
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    cell = cell_from_args(parser, args)
    logging.basicConfig(level=logging.INFO, format="planner: %(message)s")
    config = config_from_args(args, cell)
    try:
        check_slip(config, cell.magnet.slip_accel_m_s2)
    except ValueError as exc:
        parser.error(str(exc))
    init_recording(SERVICE_NAME)
    service = PlannerService(config, bus.options_from_args(args))
    logging.info(
        "serving plans for cell %s: %s",
        cell.name,
        {k: v for k, v in dataclasses.asdict(config).items() if k != "geometry"},
    )
    service.run()
    close_recording()
    return 0


if __name__ == "__main__":
    sys.exit(main())
