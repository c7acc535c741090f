"""What recording costs the sim while an arm moves (prints; not a test): the planner's capture
example executed through the sim's bus adapter with Rerun off (the baseline: physics and arm
state publication only), then with Rerun on, writing to a file, twice each, in the same run.

    MUJOCO_GL=egl .venv/bin/python bench/bench_sim_recording.py [--repeat N]

The adapter samples arms and moving pieces at recording.motion_hz() (30 Hz of sim time) and
sends each motion's samples as one rr.send_columns an entity; one rr.log a sample (before)
made the sim 2.5-4x slower with recording on than off.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MUJOCO_GL", "egl")

import rerun as rr

from services.common import bus, geometry, recording
from services.planner.core import plan_move
from services.planner.examples import CASES, CONFIG
from services.sim.adapter import SimAdapter
from services.sim.world import World


def run(rerun_on: bool, repeat: int) -> tuple[float, float]:
    """(sim s, wall s) of `repeat` captures through a SimAdapter."""
    recording._enabled = rerun_on  # the adapter logs through services.common.recording
    world = World()
    service = bus.Service("bench_sim", bus.BusOptions(connect=()))
    adapter = SimAdapter(world, service, rerun_enabled=rerun_on)
    req = CASES["capture"]
    arm = geometry.ARM_OF_COLOR["white" if " w " in req.fen else "black"]
    sim_s = wall_s = 0.0
    try:
        for _ in range(repeat):
            world.reset(req.fen)
            plan, _ = plan_move(dataclasses.replace(req, discard_slot=world.free_tray_slot(arm)),
                                CONFIG)
            sim0, wall0 = world.time_s, time.perf_counter()
            adapter.on_trajectory(plan.trajectory.arm, plan.trajectory)
            wall_s += time.perf_counter() - wall0
            sim_s += world.time_s - sim0
    finally:
        service.close()
        world.close()
        recording._enabled = False
    return sim_s, wall_s


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=4)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rr.init(recording.APPLICATION_ID, recording_id="bench-sim-recording", spawn=False)
        rr.save(str(Path(tmp) / "bench.rrd"))
        run(False, 1)  # warm-up: the first motion of a process is slower either way
        for label, on in (("recording off (baseline)", False), ("recording on", True)) * 2:
            sim_s, wall_s = run(on, args.repeat)
            print(f"{label:25} {sim_s:6.1f} s of sim in {wall_s:5.2f} s wall = "
                  f"{sim_s / wall_s:5.1f}x real time")
        rr.disconnect()
    print(f"load average (1 min) {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
