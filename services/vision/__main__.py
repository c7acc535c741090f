"""python -m services.vision: the vision service (camera image -> board)."""

from __future__ import annotations

import argparse
import logging

import cv2

from services.common import bus
from services.common.cell import add_cell_argument, cell_from_args
from services.vision.adapter import run
from services.vision.config import for_cell


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m services.vision", description=__doc__)
    bus.add_bus_arguments(parser)
    bus.add_replica_argument(parser)
    add_cell_argument(parser)
    args = parser.parse_args()
    config = for_cell(cell_from_args(parser, args))
    logging.basicConfig(level=logging.INFO)
    # Vision's images are small: OpenCV's worker threads cost more to wake than they save
    # (connected components took 2 ms instead of 0.3 ms on a busy 2-core machine).
    cv2.setNumThreads(1)
    run(bus.options_from_args(args), config)


if __name__ == "__main__":
    main()
