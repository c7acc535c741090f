"""`python -m services.webplay`: the page a human plays the robot from (issue 26).

Serves the page and its WebSocket on 127.0.0.1:PORT (default 8080) and prints the URL to
open, with the token that lets that page move (fresh each start, or $CHESSBOT_WEBPLAY_TOKEN);
the game itself is the conductor's (run with `--play-web` or `--human-input bus`).
`--allow-remote --host ADDR` binds another address, and says so: anyone who can reach it and
has the URL can move.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import logging
import os
import signal
import sys
from collections.abc import Callable

from aiohttp import web

from services.common import bus
from services.webplay import core
from services.webplay.adapter import WebPlay

NAME = "webplay"
TOKEN_ENV = "CHESSBOT_WEBPLAY_TOKEN"
"""The URL's token when the starter chose it (default: a fresh random one)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.webplay", description=__doc__)
    bus.add_bus_arguments(p)
    p.add_argument("--port", type=int, default=8080, help="TCP port of the page (default 8080)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (anything but loopback needs --allow-remote)",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow --host off loopback: other machines can reach the page",
    )
    p.add_argument(
        "--rerun-url",
        default="",
        help="Rerun's web viewer URL, embedded beside the board (run_all.sh --web)",
    )
    p.add_argument(
        "--idle-release-s",
        type=float,
        default=core.IDLE_RELEASE_S,
        help="a tab holding the move that sent nothing for this long gives it up "
        "to another tab with the token (default 3600)",
    )
    return p


def check_host(host: str, allow_remote: bool) -> str | None:
    """Why `host` may not be bound, or None."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return f"--host {host!r} is not an IP address"
    if not loopback and not allow_remote:
        return (
            f"--host {host} is reachable from other machines: add --allow-remote if that is meant"
        )
    return None


async def serve(play: WebPlay, host: str, port: int, ready: Callable[[], None]) -> None:
    """Serve until SIGINT/SIGTERM; `ready` once the page can be opened."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    play.subscribe(loop)
    runner = web.AppRunner(play.app(), access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    await site.start()
    play.service.announce()
    ready()
    await stop.wait()
    for ws in list(play.sockets.values()):
        await ws.close()
    await runner.cleanup()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    why = check_host(args.host, args.allow_remote)
    if why is None and not 1 <= args.port <= 65535:
        why = f"--port {args.port} must be in 1..65535"
    if why is not None:
        print(f"webplay: {why}", file=sys.stderr, flush=True)
        return 2
    logging.basicConfig(level=logging.WARNING)
    # A token given by whoever starts us (run_all.sh prints the URL itself) comes in the
    # environment, which other local users cannot read, unlike a command line.
    token = os.environ.get(TOKEN_ENV) or core.new_token()
    with bus.Service(NAME, bus.options_from_args(args)) as service:
        play = WebPlay(
            service,
            token=token,
            host=args.host,
            port=args.port,
            rerun_url=args.rerun_url,
            idle_release_s=args.idle_release_s,
        )

        def ready() -> None:
            if args.host not in ("127.0.0.1", "localhost", "::1"):
                print(
                    f"webplay: listening on {args.host}:{args.port}, reachable from other "
                    "machines (--allow-remote); only the token keeps others from moving",
                    flush=True,
                )
            print(f"webplay: play from http://{args.host}:{args.port}/?token={token}", flush=True)

        try:
            asyncio.run(serve(play, args.host, args.port, ready))
        except OSError as exc:
            print(
                f"webplay: cannot listen on {args.host}:{args.port}: {exc.strerror}",
                file=sys.stderr,
                flush=True,
            )
            return 1
        finally:
            play.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
