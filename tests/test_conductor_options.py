"""The conductor's clock and draw options, refused before anything starts (one line, exit 2)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import ROOT


def check(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.conductor", "--check", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize(
    ("option", "value", "why"),
    [
        ("--time-control", "0+0", "the base must be more than 0 seconds"),
        ("--time-control", "-300+3", "no negative values"),
        ("--time-control-white", "five minutes", "is not BASE+INC in seconds"),
        ("--time-control-black", "+3", "has an increment but no base"),
    ],
)
def test_a_malformed_time_control_is_one_line_and_exit_2(option: str, value: str, why: str) -> None:
    done = check(f"{option}={value}")
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"conductor: {option} ") and why in lines[0]


def test_good_clock_and_draw_options_pass_the_check() -> None:
    done = check("--time-control", "300+3", "--time-control-black", "60", "--no-draw-claims")
    assert done.returncode == 0, done.stderr
