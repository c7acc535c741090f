"""`python -m services.recorder sink|web|viewer`: the run's Rerun sink, web viewer, native viewer.

`sink --port P --save FILE`: a headless Rerun gRPC server on 127.0.0.1:P that every service
streams to; it appends each message to FILE as it arrives (a SIGKILL loses nothing written so
far) and replays the whole stream to every viewer that connects, late ones included. FILE that
exists already (a resumed game, a restarted sink) is kept: the new part goes to FILE-1.rrd, ...
On SIGTERM or SIGINT (the supervisor's stop at the end of a game) the server stops and FILE is
finished: Rerun's server dies on a signal without writing the footer and manifest that let a
reader index the file instead of scanning it all (`rerun rrd verify` fails without them), so
`rerun rrd merge` rewrites it beside itself with them, and the copy replaces FILE (a fraction
of a second for a whole game's 60 MB). A sink that ends any other way leaves FILE as it is.
`web --port W --sink P`: Rerun's web viewer on http://127.0.0.1:W, showing the sink.
`viewer --sink P`: the native viewer on the sink (needs a display).

The viewers exec Rerun's binary in place, so the supervisor's signals reach it directly; the
sink runs it as a child (in its process group) so that it can finish the file once it ends.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
from pathlib import Path
from types import FrameType

from services.common.recording import sink_url

SERVER_MEMORY_LIMIT = "512MiB"
"""What the sink keeps in memory for viewers that connect late (the file keeps everything)."""


def rerun_binary() -> str:
    """The Rerun CLI binary of this environment (not the Python wrapper, which would sit
    between the supervisor's signals and the server)."""
    import rerun_cli

    path = Path(rerun_cli.__file__).parent / "rerun"
    if not path.exists():
        raise SystemExit(f"recorder: Rerun's binary is missing at {path}")
    return str(path)


def free_name(path: Path) -> Path:
    """`path` if nothing is there yet, else the first free `<stem>-N<suffix>` beside it."""
    n = 0
    candidate = path
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def command(args: argparse.Namespace) -> list[str]:
    """The Rerun command line for one role (a sink's: saving to args.save as it is)."""
    exe = rerun_binary()
    if args.role == "sink":
        return [
            exe,
            "--serve-grpc",
            "--bind",
            "127.0.0.1",
            "--port",
            str(args.port),
            "--server-memory-limit",
            SERVER_MEMORY_LIMIT,
            "--save",
            str(args.save),
        ]
    if args.role == "web":
        return [
            exe,
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--web-viewer-port",
            str(args.port),
            sink_url(args.sink),
        ]
    # The native viewer also runs a server of its own: keep it on loopback too.
    return [exe, "--bind", "127.0.0.1", "--connect", sink_url(args.sink)]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m services.recorder",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    roles = p.add_subparsers(dest="role", required=True)
    sink = roles.add_parser("sink", help="the run's recording sink")
    sink.add_argument("--port", type=int, required=True, help="gRPC port on 127.0.0.1")
    sink.add_argument("--save", required=True, help="the .rrd file written as the game goes")
    web = roles.add_parser("web", help="Rerun's web viewer on the sink")
    web.add_argument("--port", type=int, required=True, help="HTTP port on 127.0.0.1")
    web.add_argument("--sink", type=int, required=True, help="the sink's gRPC port")
    viewer = roles.add_parser("viewer", help="the native viewer on the sink")
    viewer.add_argument("--sink", type=int, required=True, help="the sink's gRPC port")
    args = p.parse_args(argv)
    for name in ("port", "sink"):
        value = getattr(args, name, None)
        if value is not None and not 0 < value < 65536:
            p.error(f"--{name} {value}: want a TCP port, 1-65535")
    return args


def finish(path: Path) -> str | None:
    """Rewrite a recording that its server left without footer and manifest, in place (a
    copy beside it replaces it only once complete); None when done, else what went wrong."""
    if not path.exists() or path.stat().st_size == 0:
        return None
    copy = path.with_name(path.name + ".finishing")
    merged = subprocess.run(
        [rerun_binary(), "rrd", "merge", "--continue-on-error", str(path), "-o", str(copy)],
        capture_output=True,
        text=True,
    )
    if merged.returncode != 0 or not copy.exists():
        copy.unlink(missing_ok=True)
        lines = (merged.stderr or merged.stdout).strip().splitlines()
        return lines[-1] if lines else f"rerun rrd merge exited {merged.returncode}"
    os.replace(copy, path)
    return None


def run_sink(args: argparse.Namespace) -> int:
    """The server as a child until it ends; a stop asked by signal finishes the file."""
    save = free_name(Path(args.save))
    save.parent.mkdir(parents=True, exist_ok=True)
    args.save = str(save)
    stopping: list[int] = []
    servers: list[subprocess.Popen[bytes]] = []

    def stop(signum: int, _frame: FrameType | None) -> None:
        stopping.append(signum)
        for server in servers:  # the signal may have been sent to this process alone
            if server.poll() is None:
                server.send_signal(signal.SIGTERM)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)
    servers.append(subprocess.Popen(command(args)))
    if stopping:
        servers[0].send_signal(signal.SIGTERM)
    code = servers[0].wait()
    if not stopping:
        return code if code >= 0 else 128 - code
    failed = finish(save)
    if failed is not None:
        print(f"recorder: {save} keeps no footer: {failed}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    if args.role == "sink":
        return run_sink(args)
    argv_out = command(args)
    sys.stdout.flush()
    os.execv(argv_out[0], argv_out)
    return 0  # not reached: execv replaces this process


if __name__ == "__main__":
    sys.exit(main())
