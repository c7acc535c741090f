"""Recording size per ply: real run_all.sh games at the default recording detail and at the
documented lighter and heavier settings (the default's figure is the baseline beside them).

    .venv/bin/python bench/bench_recording.py [--plies N] [--settings default,light,camera5]
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

from services.common.loopback import free_port

ROOT = Path(__file__).resolve().parent.parent
SETTINGS = {
    "default": [],
    "light": ["--record-motion-hz", "10", "--record-batch-s", "4"],
    "camera5": ["--record-camera-hz", "5"],
}
"""run_all.sh options of each setting (docs/RECORDING.md)."""


def one_game(out: Path, plies: int, extra: list[str]) -> tuple[int, float]:
    """Recording bytes and wall seconds of one game of `plies` plies."""
    started = time.monotonic()
    done = subprocess.run(
        [
            "bash",
            "deploy/run_all.sh",
            "--bus",
            f"tcp/127.0.0.1:{free_port()}",
            "--out",
            str(out),
            "--max-plies",
            str(plies),
            "--movetime",
            "0.05",
            "--seed",
            "1",
            *extra,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=3600,
    )
    if done.returncode != 0:
        raise SystemExit(f"run_all failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
    played = sum(1 for line in done.stdout.splitlines() if line.startswith("ply "))
    if played != plies:
        raise SystemExit(f"played {played} plies, wanted {plies}")
    return (out / "recording.rrd").stat().st_size, time.monotonic() - started


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--plies", type=int, default=20)
    p.add_argument("--settings", default="default,light,camera5")
    args = p.parse_args()
    names = args.settings.split(",")
    for name in names:
        if name not in SETTINGS:
            raise SystemExit(f"--settings: {name!r} is not one of {', '.join(SETTINGS)}")
    print(f"{'setting':<9} {'plies':>5} {'MB':>7} {'kB/ply':>7} {'100 plies MB':>13} {'wall s':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            size, wall = one_game(Path(tmp) / name, args.plies, SETTINGS[name])
            per_ply = size / args.plies
            print(
                f"{name:<9} {args.plies:>5} {size / 1e6:>7.2f} {per_ply / 1e3:>7.1f} "
                f"{per_ply * 100 / 1e6:>13.1f} {wall:>7.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
