"""`python -m services.supervisor.guard`: stops the supervisor's services when it dies.

The supervisor writes the process group of every service it starts to this process's standard
input, one number a line. End of input means the supervisor is gone, however it died (SIGKILL
included): every group gets SIGTERM, and SIGKILL if anything is left after GRACE_S. A
service's own children are in its group, so nothing it started outlives it either.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time

GRACE_S = 5.0


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stop_groups(pgids: set[int], grace_s: float = GRACE_S) -> None:
    """SIGTERM each group, then SIGKILL the ones still alive after grace_s."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pgid in pgids:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pgid, sig)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(group_alive(p) for p in pgids):
            time.sleep(0.05)


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor decides when to stop
    pgids: set[int] = set()
    for line in sys.stdin:
        if line.strip().isdigit():
            pgids.add(int(line))
    stop_groups({p for p in pgids if group_alive(p)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
