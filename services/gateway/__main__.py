"""`python -m services.gateway inbound|hardware`: the paper's UDP protocol <-> the bus.

    inbound   a UDP controller drives the sim: listens on --udp-listen (default
              127.0.0.1:8555), a bus client of the robot routes (liveliness "gateway-inbound").
    hardware  the sim's place on the bus (liveliness "gateway-hardware"): serves the robot
              routes and drives the robot at --robot udp://HOST:PORT from --local-port 8556.

Dialects (docs/PROTOCOL.md): `tagged` (default) is Table 3 plus `<seq>#` tags, timed plans
and the `reserve` space; `paper` is Table 3 alone. hardware: `--robot
udp://HOST:PORT?dialect=paper` or `--dialect paper` (the URL wins if both are given and
differ: that is refused). inbound: `--dialect paper` is a strict Table 3 robot that refuses
tags and extensions with `err`.

A socket error ends the process with status 1 (its supervisor restarts it).

Bus flags (--bus, --cell, ...) are the same as every service's; the UDP address flag is
`--udp-listen` because `--listen` is already the Zenoh listen endpoint.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from typing import TYPE_CHECKING

from schemas.messages import DIALECTS
from services.common import bus, recording
from services.common.cell import Cell, add_cell_argument, cell_from_args
from services.gateway import protocol as proto
from services.gateway.check import is_loopback, robot_target
from services.gateway.subsample import TOLERANCE_M

if TYPE_CHECKING:
    from services.gateway.hardware import UdpChannel, UdpRobot
    from services.gateway.monitor import LinkMonitor
    from services.gateway.reliability import Link, PaperLink

DEFAULT_UDP_LISTEN = "127.0.0.1:8555"
DEFAULT_ROBOT = "udp://127.0.0.1:8555"
DEFAULT_LOCAL_PORT = 8556


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise argparse.ArgumentTypeError(f"{text!r}: want HOST:PORT")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m services.gateway",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    bus.add_bus_arguments(p)
    p.add_argument("role", choices=("inbound", "hardware"))
    _add_address_arguments(p)
    _add_link_arguments(p)
    p.add_argument(
        "--safety-monitor",
        choices=("on", "off"),
        default="off",
        help="hardware: watch the robot's camera while an arm moves and halt it "
        "for an intrusion (tagged: `i` on a second socket during a plan, `h` "
        "to halt; paper: an `i` between commands, which wait while something "
        "is in the view)",
    )
    p.add_argument("--log-level", default="INFO")
    add_cell_argument(p)
    return p


def _add_address_arguments(p: argparse.ArgumentParser) -> None:
    """The UDP addresses: where inbound listens, where the robot is, which may be remote."""
    p.add_argument(
        "--udp-listen",
        type=_host_port,
        default=_host_port(DEFAULT_UDP_LISTEN),
        help="inbound: UDP address to listen on (default %(default)s)",
    )
    p.add_argument(
        "--robot",
        default=DEFAULT_ROBOT,
        help="hardware: the robot's UDP address (default %(default)s)",
    )
    p.add_argument(
        "--local-host",
        default="127.0.0.1",
        help="hardware: local address to send from (default %(default)s)",
    )
    p.add_argument(
        "--local-port",
        type=int,
        default=DEFAULT_LOCAL_PORT,
        help="hardware: local UDP port (default %(default)s; 0: any free port)",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a non-loopback UDP address (off by default: loopback only)",
    )


def _add_link_arguments(p: argparse.ArgumentParser) -> None:
    """The UDP link to the robot: its dialect, its resends, deadlines and tolerance."""
    p.add_argument(
        "--tolerance-mm",
        type=float,
        default=TOLERANCE_M * 1000,
        help="hardware: path-following tolerance of the `a` stream (the "
        "default keeps the planner's clearance, see subsample.TOLERANCE_M)",
    )
    p.add_argument(
        "--resend-s",
        type=float,
        default=0.2,
        help="hardware: resend a command after this much silence",
    )
    p.add_argument(
        "--move-deadline-s",
        type=float,
        default=20.0,
        help="hardware: give up on one `a` (a `g`: past its plan's end) after this long",
    )
    p.add_argument(
        "--command-deadline-s",
        type=float,
        default=10.0,
        help="hardware: give up on r, i, p, m after this long",
    )
    p.add_argument(
        "--dialect",
        choices=DIALECTS,
        default=None,
        help="protocol dialect (default tagged; hardware: or ?dialect= in --robot)",
    )
    p.add_argument(
        "--move-resend-s",
        type=float,
        default=None,
        help="hardware: resend an `a` or `g` after this long (default: --resend-s "
        "tagged, 2.0 paper: an untagged copy of a move runs again)",
    )
    p.add_argument(
        "--settle-s",
        type=float,
        default=0.2,
        help="hardware, paper dialect: the network's reordering window; after a "
        "resent command the link waits this long around an `r` probe",
    )


def run_inbound(args: argparse.Namespace, cell: Cell) -> int:
    from services.gateway.inbound import InboundGateway

    if not is_loopback(args.udp_listen[0]) and not args.allow_remote:
        print(
            f"gateway: {args.udp_listen[0]} is not loopback; pass --allow-remote", file=sys.stderr
        )
        return 2
    failed: list[BaseException] = []
    with bus.Service("gateway-inbound", bus.options_from_args(args)) as service:

        def fatal(exc: BaseException) -> None:
            failed.append(exc)
            service.stop()

        try:
            gateway = InboundGateway(
                service,
                args.udp_listen,
                cell=cell,
                dialect=args.dialect or "tagged",
                on_fatal=fatal,
            )
        except OSError as exc:
            print(f"gateway: cannot listen on {args.udp_listen}: {exc}", file=sys.stderr)
            return 1
        except ValueError as exc:
            print(f"gateway: --cell-file: {exc}", file=sys.stderr)
            return 2
        service.install_signal_handlers()
        gateway.start()
        host, port = gateway.address
        logging.getLogger("chessbot.gateway").info("inbound: UDP on %s:%d", host, port)
        print(
            f"gateway inbound: listening on udp://{host}:{port} ({gateway.dialect} dialect)",
            flush=True,
        )
        try:
            service.serve()
        finally:
            gateway.close()
    if failed:
        print(f"gateway: UDP receive failed: {failed[0]}", file=sys.stderr)
        return 1
    return 0


def run_hardware(args: argparse.Namespace, cell: Cell) -> int:
    from services.gateway import hardware

    try:
        image_bytes = proto.udp_image_bytes(cell.camera)
    except ValueError as exc:
        print(f"gateway: --cell-file: {exc}", file=sys.stderr)
        return 2
    try:
        robot_addr, dialect = robot_target(
            args.robot, args.dialect, args.local_host, args.allow_remote
        )
    except ValueError as exc:
        print(f"gateway: {exc}", file=sys.stderr)
        return 2
    try:
        channel = hardware.UdpChannel(robot_addr, (args.local_host, args.local_port))
    except OSError as exc:
        print(f"gateway: cannot bind {args.local_host}:{args.local_port}: {exc}", file=sys.stderr)
        return 1
    link, move_resend = _link(args, channel, dialect, image_bytes)
    robot = hardware.UdpRobot(
        link,
        move_deadline_s=args.move_deadline_s,
        command_deadline_s=args.command_deadline_s,
        move_resend_s=move_resend,
    )
    monitor = (
        _monitor(args, cell, robot, robot_addr, dialect, image_bytes)
        if args.safety_monitor == "on"
        else None
    )
    failed: list[BaseException] = []
    rerun_on = recording.init_recording("gateway-hardware")
    try:
        _serve_hardware(args, cell, robot, channel, monitor, dialect, failed)
    finally:
        logging.getLogger("chessbot.gateway").info("link: %s", link.stats.split())
        channel.close()
        if rerun_on:
            recording.close_recording()
    if failed:
        print(f"gateway: UDP link failed: {failed[0]}", file=sys.stderr)
        return 1
    return 0


def _link(
    args: argparse.Namespace, channel: UdpChannel, dialect: str, image_bytes: int
) -> tuple[Link | PaperLink, float | None]:
    """The link over `channel` for `dialect`, and the resend period of its moves."""
    from services.gateway.reliability import Link, PaperLink

    link: Link | PaperLink
    if dialect == "paper":
        link = PaperLink(
            channel.send,
            channel.receive,
            time.monotonic,
            resend_s=args.resend_s,
            settle_s=args.settle_s,
            image_bytes=image_bytes,
        )
        move_resend = 2.0 if args.move_resend_s is None else args.move_resend_s
    else:
        link = Link(
            channel.send,
            channel.receive,
            time.monotonic,
            first_seq=int(time.time() * 1000),
            resend_s=args.resend_s,
            image_bytes=image_bytes,
        )
        move_resend = args.move_resend_s
    return link, move_resend


def _serve_hardware(
    args: argparse.Namespace,
    cell: Cell,
    robot: UdpRobot,
    channel: UdpChannel,
    monitor: LinkMonitor | None,
    dialect: str,
    failed: list[BaseException],
) -> None:
    """Serve the robot routes on the bus until stopped; a fatal link error goes to `failed`."""
    from services.gateway import hardware

    with bus.Service("gateway-hardware", bus.options_from_args(args)) as service:

        def fatal(exc: BaseException) -> None:
            failed.append(exc)
            service.stop()

        hardware.serve(
            robot,
            service,
            channel=channel,
            geo=cell.geometry,
            camera=cell.camera,
            monitor=monitor,
            tolerance_m=args.tolerance_mm / 1e3,
            on_fatal=fatal,
        )
        print(
            f"gateway hardware: robot {args.robot} ({dialect} dialect) from udp://"
            f"{args.local_host}:{channel.sock.getsockname()[1]}",
            flush=True,
        )
        service.run()


def _monitor(
    args: argparse.Namespace,
    cell: Cell,
    robot: UdpRobot,
    robot_addr: tuple[str, int],
    dialect: str,
    image_bytes: int,
) -> LinkMonitor:
    """The workspace monitor: in the tagged dialect on a link of its own (a second socket,
    its own seqs: the main link waits for the `g`), in the paper dialect on the main link,
    between commands (said once, here, at start)."""
    from services.gateway import hardware
    from services.gateway.monitor import PAPER_LINE, LinkMonitor
    from services.gateway.reliability import Link

    camera = cell.camera
    if dialect == "paper":
        print(f"gateway hardware: {PAPER_LINE}", flush=True)
        return LinkMonitor(
            lambda: hardware.pixels(camera, robot.image()), None, camera=camera, geo=cell.geometry
        )
    channel = hardware.UdpChannel(robot_addr, (args.local_host, 0))
    link = Link(
        channel.send,
        channel.receive,
        time.monotonic,
        first_seq=int(time.time() * 1000),
        resend_s=args.resend_s,
        image_bytes=image_bytes,
    )
    eyes = hardware.UdpRobot(link, command_deadline_s=args.command_deadline_s)
    return LinkMonitor(
        lambda: hardware.pixels(camera, eyes.image()), eyes.halt, camera=camera, geo=cell.geometry
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    cell = cell_from_args(parser, args)
    logging.basicConfig(
        level=args.log_level, format=f"%(asctime)s gateway-{args.role} %(levelname)s %(message)s"
    )
    recording.init_recording(f"gateway-{args.role}")
    try:
        return run_inbound(args, cell) if args.role == "inbound" else run_hardware(args, cell)
    finally:
        recording.close_recording()


if __name__ == "__main__":
    sys.exit(main())
