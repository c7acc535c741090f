"""`python -m services.gateway.check URL [--dialect D] [--local-host A] [--allow-remote]`:
the hardware gateway's address checks alone, so that run_all.sh refuses a bad `--robot` in
one line before it starts anything. Exit 0 when the gateway would accept them, else 2."""

from __future__ import annotations

import argparse
import ipaddress
import sys
from urllib.parse import urlsplit

from schemas.messages import DIALECTS, Dialect

DEFAULT_DIALECT: Dialect = DIALECTS[0]
"""The dialect when neither the URL nor --dialect names one."""
WANT = " or ".join(sorted(DIALECTS))
"""The dialects, as a refusal names them."""


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or `localhost`."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def parse_robot_url(url: str) -> tuple[tuple[str, int], Dialect | None]:
    """`udp://HOST:PORT[?dialect=paper|tagged]` -> ((host, port), dialect or None);
    ValueError naming what is wrong."""
    want = f"want udp://HOST:PORT or udp://HOST:PORT?dialect={'|'.join(sorted(DIALECTS))}"
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if (
        parts.scheme != "udp"
        or not parts.hostname
        or port is None
        or parts.path not in ("", "/")
        or parts.fragment
    ):
        raise ValueError(f"robot address {url!r}: {want}")
    dialect: Dialect | None = None
    if parts.query:
        key, sep, value = parts.query.partition("=")
        if key != "dialect" or not sep:
            raise ValueError(f"robot address {url!r}: unknown option {parts.query!r}; {want}")
        if value not in DIALECTS:
            raise ValueError(f"robot address {url!r}: dialect {value!r}: want {WANT}")
        dialect = value
    return (parts.hostname, port), dialect


def robot_target(
    url: str, dialect: Dialect | None, local_host: str, allow_remote: bool
) -> tuple[tuple[str, int], Dialect]:
    """((host, port), dialect) the gateway drives; ValueError (one line) when the URL is bad,
    it contradicts --dialect, or an address is off loopback without allow_remote."""
    addr, url_dialect = parse_robot_url(url)
    if url_dialect and dialect and url_dialect != dialect:
        raise ValueError(f"--robot {url} says dialect {url_dialect}, --dialect says {dialect}")
    if not allow_remote:
        for what, host in (("robot", addr[0]), ("local address", local_host)):
            if not is_loopback(host):
                raise ValueError(
                    f"{what} {host} is not loopback; pass --allow-remote to "
                    "drive a robot on another machine"
                )
    return addr, url_dialect or dialect or DEFAULT_DIALECT


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.gateway.check", description=__doc__)
    p.add_argument("robot")
    p.add_argument("--dialect", default="")
    p.add_argument("--local-host", default="127.0.0.1")
    p.add_argument("--allow-remote", action="store_true")
    args = p.parse_args(argv)
    try:
        if args.dialect and args.dialect not in DIALECTS:
            raise ValueError(f"--dialect {args.dialect}: want {WANT}")
        robot_target(args.robot, args.dialect or None, args.local_host, args.allow_remote)
    except ValueError as exc:
        print(f"run_all: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
