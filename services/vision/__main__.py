"""python -m services.vision: the vision service (camera image -> board), told only the cell's
camera intrinsics and square size."""

from __future__ import annotations

import argparse
import logging

import cv2

from services.common import bus, run_options
from services.common.cell import add_cell_argument, cell_from_args
from services.vision.adapter import run
from services.vision.learned_core import intrinsics_for_cell


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m services.vision", description=__doc__)
    bus.add_bus_arguments(parser)
    bus.add_replica_argument(parser)
    add_cell_argument(parser)
    parser.add_argument(
        "--pipeline",
        choices=run_options.VISION_PIPELINES,
        default=run_options.VISION_PIPELINES[0],
        help="learned (the only one): the vision that learns the board from the first image "
        "of a known position, told only the cell's camera intrinsics and square size "
        "(docs/VISION.md)",
    )
    args = parser.parse_args()
    cell = cell_from_args(parser, args)
    logging.basicConfig(level=logging.INFO)
    # Vision's images are small: OpenCV's worker threads cost more to wake than they save
    # (connected components took 2 ms instead of 0.3 ms on a busy 2-core machine).
    cv2.setNumThreads(1)
    run(bus.options_from_args(args), intrinsics_for_cell(cell))


if __name__ == "__main__":
    main()
