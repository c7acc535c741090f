"""Rerun for every service: one live recording per run, streamed to one sink.

`run_all.sh` starts the run's sink (`python -m services.recorder`, a headless Rerun gRPC server
on 127.0.0.1 that writes `recording.rrd` as messages arrive) and gives every service
CHESSBOT_RERUN_URL (the sink) and CHESSBOT_RECORDING_ID (the run's recording id). Each process
streams to the sink with `rr.connect_grpc`, so viewers can watch while the game plays, nothing
is merged afterwards, and a run killed outright leaves a file holding everything up to then.
Without CHESSBOT_RERUN_URL logging is disabled, so tests and tools pay nothing.

A match (many boards) has one sink and recording per board. Pool replicas of vision, planner
and solver serve every board, so they get CHESSBOT_CELL_RECORDINGS instead (JSON: cell ->
{"url", "recording_id"}) and log each request into its board's recording (`for_cell`).

Time: every log call sits on the `sim_time` timeline (message stamps, never wall time); the
conductor adds the `ply` sequence. Entity paths and options: docs/RECORDING.md.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from services.common.geometry import ARMS

RECORDING_ID_ENV = "CHESSBOT_RECORDING_ID"
RERUN_URL_ENV = "CHESSBOT_RERUN_URL"
CELL_RECORDINGS_ENV = "CHESSBOT_CELL_RECORDINGS"
MOTION_HZ_ENV = "CHESSBOT_RECORD_MOTION_HZ"
CAMERA_HZ_ENV = "CHESSBOT_RECORD_CAMERA_HZ"
APPLICATION_ID = "chessbot"
SIM_TIMELINE = "sim_time"
PLY_TIMELINE = "ply"
DEFAULT_MOTION_HZ = 30.0
"""Arm poses and moving pieces per second of sim time while an arm moves."""
FLUSH_TICK_S = 1.0
"""How often each process sends what it logged (RERUN_FLUSH_TICK_SECS overrides it)."""
T = TypeVar("T")
_enabled = False
_cell_targets: dict[str, tuple[str, str]] = {}
"""cell -> (sink URL, recording id), for a pool replica."""
_cell_streams: dict[str, rr.RecordingStream] = {}


def sink_url(port: int) -> str:
    """The gRPC URL that services (and viewers) use to reach a sink on this port."""
    return f"rerun+http://127.0.0.1:{port}/proxy"


def init_recording(service: str, *, blueprint: bool = False) -> bool:
    """Stream to the run's sink if one is configured; return True when logging is on.

    `blueprint`: also send the layout (one process per run does: the conductor; send_layout)."""
    global _enabled
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    # Batches of about a second: each message costs ~1.5 kB of framing (the gRPC sink
    # otherwise sends nearly every row alone), and a viewer lags the game by at most that.
    os.environ.setdefault("RERUN_FLUSH_TICK_SECS", str(FLUSH_TICK_S))
    cells = os.environ.get(CELL_RECORDINGS_ENV)
    if cells:
        _cell_targets.update(cell_targets(cells))
        _enabled = False
        return bool(_cell_targets)
    url = os.environ.get(RERUN_URL_ENV)
    recording_id = os.environ.get(RECORDING_ID_ENV)
    if not url or not recording_id:
        _enabled = False
        return False
    rr.init(APPLICATION_ID, recording_id=recording_id, spawn=False)
    rr.connect_grpc(url)
    if blueprint:
        send_layout()
    _enabled = True
    return True


def cell_targets(text: str) -> dict[str, tuple[str, str]]:
    """CHESSBOT_CELL_RECORDINGS parsed: cell -> (sink URL, recording id); ValueError naming
    what is wrong."""
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{CELL_RECORDINGS_ENV} is not JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise ValueError(
            f'{CELL_RECORDINGS_ENV} must be an object of cell -> {{"url", "recording_id"}}'
        )
    out: dict[str, tuple[str, str]] = {}
    for cell, target in raw.items():
        if not (
            isinstance(target, dict)
            and isinstance(target.get("url"), str)
            and isinstance(target.get("recording_id"), str)
        ):
            raise ValueError(
                f'{CELL_RECORDINGS_ENV}: cell {cell!r} wants {{"url": ..., "recording_id": ...}}'
            )
        out[str(cell)] = (target["url"], target["recording_id"])
    return out


@contextmanager
def for_cell(cell: str) -> Iterator[None]:
    """Log what follows into this board's recording, when this process is a pool replica that
    was given the match's recordings (else: no change). One stream per board, opened on the
    board's first request."""
    global _enabled
    target = _cell_targets.get(cell)
    if target is None:
        yield
        return
    stream = _cell_streams.get(cell)
    if stream is None:
        stream = rr.RecordingStream(APPLICATION_ID, recording_id=target[1])
        stream.connect_grpc(target[0])
        _cell_streams[cell] = stream
    was_enabled = _enabled
    previous = rr.set_thread_local_data_recording(stream)
    _enabled = True
    try:
        yield
    finally:
        _enabled = was_enabled
        rr.set_thread_local_data_recording(previous)


def per_cell(handler: Callable[[Any], T]) -> Callable[[Any, str], T]:
    """A request handler that logs into the recording of the cell the request came from."""

    def in_cell(request: Any, cell: str) -> T:
        with for_cell(cell):
            return handler(request)

    return in_cell


def enabled() -> bool:
    """True when this process streams to the run's recording (skip costly preparation if not)."""
    return _enabled


def _rate(env: str, default: float) -> float:
    try:
        value = float(os.environ.get(env, default))
    except ValueError:
        return default
    return value if value >= 0 and np.isfinite(value) else default


def motion_hz() -> float:
    """Arm and moving-piece log rate, Hz of sim time (CHESSBOT_RECORD_MOTION_HZ; 0 = only at
    the start and end of each motion)."""
    return _rate(MOTION_HZ_ENV, DEFAULT_MOTION_HZ)


def camera_hz() -> float:
    """Extra camera frames per second of sim time while an arm moves (CHESSBOT_RECORD_CAMERA_HZ;
    default 0: only the images vision gets are recorded)."""
    return _rate(CAMERA_HZ_ENV, 0.0)


def set_sim_time(stamp_s: float) -> None:
    """Put the following log calls at this sim time."""
    if _enabled:
        rr.set_time(SIM_TIMELINE, duration=stamp_s)


def set_ply(ply: int) -> None:
    """Put the following log calls at this ply (the `ply` timeline: confirmed plies)."""
    if _enabled:
        rr.set_time(PLY_TIMELINE, sequence=ply)


def log(entity_path: str, *entities: Any, static: bool = False) -> None:
    """rr.log when recording is on; nothing otherwise."""
    if _enabled:
        rr.log(entity_path, *entities, static=static)


def note(service: str, text: str, *, level: str = "INFO") -> None:
    """One line in the recording's text log (`log/<service>`): moves, refusals, faults."""
    if _enabled:
        rr.log(f"log/{service}", rr.TextLog(text, level=level))


MAGNET_ON_RGB = (220, 30, 30)
MAGNET_OFF_RGB = (90, 90, 90)
TIP_RADIUS_M = 0.01


def _tip_label(magnet_on: bool, label: str | None) -> str:
    return label or ("on" if magnet_on else "off")


def log_tip(
    arm: str, xyz: tuple[float, float, float], *, magnet_on: bool, label: str | None = None
) -> None:
    """An arm's magnet tip in the scene (`scene/arm/<arm>/magnet`), red while it is on."""
    if _enabled:
        rr.log(
            f"scene/arm/{arm}/magnet",
            rr.Points3D(
                [xyz],
                radii=TIP_RADIUS_M,
                colors=[MAGNET_ON_RGB if magnet_on else MAGNET_OFF_RGB],
                labels=[_tip_label(magnet_on, label)],
            ),
        )


def send_tips(
    arm: str,
    times_s: list[float],
    xyz: list[tuple[float, float, float]],
    magnet_on: list[bool],
    labels: list[str | None],
) -> None:
    """`log_tip` for many sim times at once (one row each, the same content)."""
    if _enabled and times_s:
        send_rows(
            f"scene/arm/{arm}/magnet",
            times_s,
            rr.Points3D.columns(
                positions=xyz,
                radii=[TIP_RADIUS_M] * len(xyz),
                colors=[MAGNET_ON_RGB if on else MAGNET_OFF_RGB for on in magnet_on],
                labels=[_tip_label(on, lb) for on, lb in zip(magnet_on, labels, strict=True)],
            ),
        )


def send_rows(entity_path: str, times_s: Any, columns: Any) -> None:
    """Rows of an entity, row i at sim time times_s[i] (rr.send_columns): one call for a
    whole motion instead of one rr.log a sample, which cost the sim more than its physics."""
    if _enabled and len(times_s):
        # Rounded to the nanosecond as set_time rounds (TimeColumn would truncate floats).
        nanos = np.round(np.asarray(times_s, np.float64) * 1e9).astype("timedelta64[ns]")
        rr.send_columns(
            entity_path, indexes=[rr.TimeColumn(SIM_TIMELINE, duration=nanos)], columns=columns
        )


def send_series(entity_path: str, times_s: np.ndarray, values: np.ndarray) -> None:
    """A whole curve at once, each value (or row of values) at its sim time (a plan)."""
    if _enabled and len(times_s):
        send_rows(entity_path, times_s, rr.Scalars.columns(scalars=values))


def png(pixels: np.ndarray) -> rr.EncodedImage:
    """A camera frame as a lossless PNG (a third of the raw size; replay needs exact pixels)."""
    import cv2

    pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR) if pixels.ndim == 3 else pixels
    ok, data = cv2.imencode(".png", np.ascontiguousarray(pixels))
    if not ok:
        raise ValueError("PNG encoding of a camera frame failed")
    return rr.EncodedImage(contents=data.tobytes(), media_type="image/png")


def default_blueprint() -> rrb.Blueprint:
    """The layout the viewer opens with: scene, camera + vision, board, the workspace
    monitor's depth and mask, motion plots, log;
    the time cursor follows the newest data (a live game)."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="3D scene", origin="/scene"),
                rrb.TextLogView(name="moves, refusals, faults", origin="/log"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(name="camera + vision", origin="/camera"),
                    rrb.Spatial2DView(name="board", origin="/board"),
                    rrb.Spatial2DView(name="workspace monitor", origin="/monitor"),
                ),
                rrb.Tabs(
                    rrb.TimeSeriesView(
                        name="tip speed (m/s)",
                        origin="/motion",
                        contents=[f"/motion/{arm}/tip_speed/**" for arm in ARMS],
                    ),
                    rrb.TimeSeriesView(
                        name="joints (rad, quill m)",
                        origin="/motion",
                        contents=[f"/motion/{arm}/joints/**" for arm in ARMS],
                    ),
                ),
                row_shares=[3, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=SIM_TIMELINE, play_state="following"),
    )


def send_layout() -> None:
    """Send default_blueprint() as the active and the default layout of the application.

    Active, not only default: the sink replays its stream in arrival order to every viewer
    that connects, late ones included, and by the time the conductor starts the sim has
    logged already; a viewer that has data and no blueprint yet makes its own automatic one
    (a grid of a dozen views), and a default arriving after that is not applied. An
    activation is, whenever it arrives."""
    rr.send_blueprint(default_blueprint(), make_active=True, make_default=True)


def flush_soon() -> None:
    """Start sending what is batched now, without waiting for it."""
    if _enabled:
        stream = rr.get_data_recording()
        if stream is not None:
            stream.flush(timeout_sec=0.0)


def close_recording() -> None:
    """Flush what is buffered to the sink and close (call on clean shutdown)."""
    for cell_stream in _cell_streams.values():
        cell_stream.flush(timeout_sec=5.0)
        cell_stream.disconnect()
    if _enabled:
        stream = rr.get_global_data_recording()
        if stream is not None:
            stream.flush(timeout_sec=5.0)
        rr.disconnect()


def decode_png(data: bytes) -> np.ndarray:
    """The pixels of a frame that `png` encoded (RGB order for colour frames)."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("not a PNG image")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img)
