"""`python -m services.router --listen tcp/127.0.0.1:7447`: a Zenoh router in a Python process.

No zenohd binary is needed: a session of the eclipse-zenoh package in router mode routes for
the peers that connect.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time

from services.common.bus import DEFAULT_ENDPOINT, BusOptions, open_session

CLOSE_TIMEOUT_S = 3.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.router", description=__doc__)
    parser.add_argument(
        "--listen", default=DEFAULT_ENDPOINT, help="endpoint to listen on (default %(default)s)"
    )
    parser.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file instead")
    args = parser.parse_args(argv)
    # A plain flag: Event.set() in a handler can deadlock on the lock Event.wait() holds.
    stop_signal: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop_signal.append(signum))
    options = BusOptions(
        connect=(), listen=(args.listen,), mode="router", config_file=args.zenoh_config
    )
    where = f"the endpoints of {args.zenoh_config}" if args.zenoh_config else args.listen
    try:
        session = open_session(options)
    except Exception as exc:
        print(f"router: cannot listen on {where}: {exc}", file=sys.stderr)
        return 1
    print(f"router: listening on {where}", flush=True)
    while not stop_signal:
        time.sleep(0.2)
    # Closing waits for the links to wind down; a peer killed without goodbye can hold that
    # up, and a router asked to stop must stop: give it CLOSE_TIMEOUT_S, then leave anyway.
    closer = threading.Thread(target=session.close, daemon=True)
    closer.start()
    closer.join(CLOSE_TIMEOUT_S)
    if closer.is_alive():
        print(f"router: links did not close within {CLOSE_TIMEOUT_S} s; exiting", flush=True)
        os._exit(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
