"""The vision service on the bus: detect move, read board, calibrate, each cell read by the
vision that learns it (learned_core.LearnedCore); logs to Rerun."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

import chess
import numpy as np

from schemas import keys
from schemas.keys import Routes
from schemas.messages import (
    CalibrateReply,
    CameraIntrinsics,
    DetectMoveReply,
    DetectMoveRequest,
    Image,
    ReadBoardReply,
    ReadBoardRequest,
)
from services.common import image_codec, recording
from services.common.bus import BusOptions, Service
from services.common.refusal import Refused
from services.vision.board_pose import BoardNotFound
from services.vision.learned import MoveResult as LearnedMoveResult
from services.vision.learned import PositionMismatch
from services.vision.learned_core import LearnedCore
from services.vision.look import CannotLearn

NAME = "vision"
log = logging.getLogger(NAME)


def off_centre_fields(offsets: dict[str, tuple[float, float]]) -> dict[str, Any]:
    """The off_centre_mm / off_centre_xy_m reply fields of measured offsets."""
    return {
        "off_centre_mm": {
            sq: round(math.hypot(dx, dy) * 1e3, 2) for sq, (dx, dy) in offsets.items()
        },
        "off_centre_xy_m": {sq: (round(dx, 5), round(dy, 5)) for sq, (dx, dy) in offsets.items()},
    }


def record(cell: str, stamp_s: float, draw: Callable[[], None]) -> None:
    """One detection's overlay (`draw`) into the cell's recording, at the after-image's sim
    time."""
    try:
        with recording.for_cell(cell):
            if recording.enabled():
                recording.set_sim_time(stamp_s)
                draw()
    except Exception:  # a failed overlay must not stop the ones after it
        log.exception("vision overlay of cell %s not recorded", cell)


def log_detection(
    heat: np.ndarray, outline: dict[str, np.ndarray], result: LearnedMoveResult
) -> None:
    """Vision's view on the camera image (`camera/image/changed`, `camera/image/move`) and the
    per-square change (`vision/square_heat`, 8 x 8, rank 8 first)."""
    import rerun as rr

    recording.log("vision/square_heat", rr.Tensor(heat, dim_names=("rank", "file")))
    changed = changed_squares(heat, result)
    recording.log(
        "camera/image/changed",
        rr.LineStrips2D(
            [outline[sq] for sq in changed],
            colors=(255, 200, 0),
            radii=0.6,
            labels=list(changed),
        ),
    )
    if result.move_uci:
        a, b = result.move_uci[:2], result.move_uci[2:4]
        ca, cb = outline[a][:4].mean(axis=0), outline[b][:4].mean(axis=0)
        recording.log(
            "camera/image/move",
            rr.Arrows2D(
                origins=[ca],
                vectors=[cb - ca],
                colors=(40, 220, 40),
                radii=1.0,
                labels=[f"{result.move_uci} ({result.confidence:.2f})"],
            ),
        )
    else:
        recording.log("camera/image/move", rr.Clear(recursive=False))
    text = (
        f"{result.move_uci} ({result.confidence:.2f}), runner-up {result.runner_up_uci}"
        if result.move_uci
        else f"desync {', '.join(result.desync_squares)}: {result.reason}"
    )
    recording.note(NAME, text, level="INFO" if result.move_uci else "WARN")


def move_reply(
    result: LearnedMoveResult,
    vision_ms: float,
    offsets: dict[str, tuple[float, float]],
) -> DetectMoveReply:
    """The reply to detect_move from either pipeline's result."""
    return DetectMoveReply(
        move_uci=result.move_uci,
        confidence=result.confidence,
        runner_up_uci=result.runner_up_uci,
        runner_up_confidence=result.runner_up_confidence,
        desync_squares=result.desync_squares,
        reason=result.reason,
        vision_ms=vision_ms,
        **off_centre_fields(offsets),
    )


class LearnedVisionService:
    """Handlers around one LearnedCore per cell: detect move, read board and calibrate,
    answered by the vision that learns each board from its first image of a known position,
    with the moved pieces' and a read board's off-centre offsets (the conductor's
    re-centring), and the detection's overlay in the recording and on a page."""

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        after_reply: Callable[[Callable[[], None]], None] | None = None,
        overlay: OverlaySink | None = None,
    ) -> None:
        self.intrinsics = intrinsics
        self.cores: dict[str, LearnedCore] = {}
        self._told: set[str] = set()
        self._after_reply = after_reply or (lambda work: work())
        """Where a detection's overlay is logged (`Service.after_reply`: once the reply has
        gone)."""
        self._overlay = overlay
        """Where the detection's overlay goes as an image (a player's page), if anywhere."""

    def core(self, cell: str) -> LearnedCore:
        core = self.cores.get(cell)
        if core is None:
            core = self.cores[cell] = LearnedCore(self.intrinsics)
        return core

    def _say_learned(self, cell: str, core: LearnedCore) -> None:
        """One line when a cell's board is first learned: what vision cannot measure there."""
        if cell in self._told or not core.learned:
            return
        self._told.add(cell)
        log.info("cell %s: board learned from the first image of a known position", cell)
        for color, off_m in core.unmeasured().items():
            log.info(
                "cell %s: %s pieces' off-centre offsets not measured (the centred learning "
                "image read %.1f mm off at the median); nothing is re-centred for them",
                cell,
                color,
                off_m * 1e3,
            )

    def calibrate(self, msg: Image, cell: str) -> CalibrateReply:
        ok, corners, detail = self.core(cell).calibrate(image_codec.decode(msg))
        return CalibrateReply(ok=ok, corners_px=corners, detail=detail)

    def detect_move(self, req: DetectMoveRequest, cell: str) -> DetectMoveReply:
        started = time.perf_counter()
        before = image_codec.decode(req.image_before)
        after = image_codec.decode(req.image_after)
        core = self.core(cell)
        try:
            result = core.detect_move(req.fen_before, before, after)
        except (BoardNotFound, CannotLearn, PositionMismatch, ValueError) as exc:
            raise Refused("no_board", str(exc)) from None
        self._say_learned(cell, core)
        offsets = (
            core.off_centre_after(req.fen_before, result.move_uci, after)
            if result.move_uci is not None
            else {}
        )
        ms = (time.perf_counter() - started) * 1e3
        self._show(cell, core, result, after, req.image_after.stamp_s)
        return move_reply(result, ms, offsets)

    def _show(
        self,
        cell: str,
        core: LearnedCore,
        result: LearnedMoveResult,
        after: np.ndarray,
        stamp_s: float,
    ) -> None:
        """The detection's overlay, once the reply has gone: into the recording, and to a
        page that watches the cell."""
        heat, outline = core.square_heat(), core.square_outlines_px()
        if heat is None or not outline:
            return
        self._after_reply(
            lambda: record(cell, stamp_s, lambda: log_detection(heat, outline, result))
        )
        sink = self._overlay
        if sink is not None and sink.wanted(cell):
            changed = changed_squares(heat, result)
            self._after_reply(
                lambda: sink.put(
                    cell, overlay_image(after, outline, changed, result.move_uci, stamp_s)
                )
            )

    def read_board(self, req: ReadBoardRequest, cell: str) -> ReadBoardReply:
        started = time.perf_counter()
        core = self.core(cell)
        squares = _squares(req.off_centre_squares)
        try:
            read = core.read_board(image_codec.decode(req.image), req.expected_fen, squares)
        except (BoardNotFound, CannotLearn, ValueError) as exc:
            raise Refused("no_board", str(exc)) from None
        self._say_learned(cell, core)
        return ReadBoardReply(
            placement=read.placement,
            mismatched_squares=read.mismatched,
            matches_expected=read.matches,
            vision_ms=(time.perf_counter() - started) * 1e3,
            **off_centre_fields(read.off_centre_m),
        )


def _squares(names: tuple[str, ...] | None) -> set[int] | None:
    """The squares a request names (None: not limited); Refused bad_request naming one that
    is not a square."""
    if names is None:
        return None
    try:
        return {chess.parse_square(n) for n in names}
    except ValueError:
        bad = next(n for n in names if n not in chess.SQUARE_NAMES)
        raise Refused("bad_request", f"off_centre_squares: {bad!r} is not a square") from None


class OverlaySink:
    """`vision/overlay` of each cell, published only while someone subscribes (a page)."""

    def __init__(self, service: Service):
        self.service = service
        self._publishers: dict[str, Any] = {}

    def _publisher(self, cell: str) -> Any:
        pub = self._publishers.get(cell)
        if pub is None:
            pub = self._publishers[cell] = self.service.session.declare_publisher(
                keys.build(Routes.VISION_OVERLAY, cell)
            )
        return pub

    def wanted(self, cell: str) -> bool:
        return bool(self._publisher(cell).matching_status.matching)

    def put(self, cell: str, image: Image) -> None:
        self._publisher(cell).put(image.to_wire())


def overlay_image(
    after_px: np.ndarray,
    outline: dict[str, np.ndarray],
    changed: tuple[str, ...],
    move_uci: str | None,
    stamp_s: float,
) -> Image:
    """The after-image in colour with what vision saw drawn on it: the squares that changed
    (yellow) and the detected move (a green arrow), as the recording's overlay shows them."""
    import cv2

    rgb = (
        np.ascontiguousarray(np.repeat(after_px[:, :, None], 3, axis=2))
        if after_px.ndim == 2
        else after_px.copy()
    )
    for sq in changed:
        pts = np.round(outline[sq] - 0.5).astype(np.int32)
        cv2.polylines(rgb, [pts], True, (255, 200, 0), 1, cv2.LINE_AA)
    if move_uci:
        a = outline[move_uci[:2]][:4].mean(axis=0) - 0.5
        b = outline[move_uci[2:4]][:4].mean(axis=0) - 0.5
        cv2.arrowedLine(
            rgb,
            (int(a[0]), int(a[1])),
            (int(b[0]), int(b[1])),
            (40, 220, 40),
            2,
            cv2.LINE_AA,
            tipLength=0.25,
        )
    return image_codec.encode(rgb, stamp_s)


def changed_squares(heat: np.ndarray, result: LearnedMoveResult) -> tuple[str, ...]:
    """The squares vision saw change: the desync squares, or the move's squares and every
    square with at least half the strongest change."""
    if not result.move_uci:
        return result.desync_squares
    strong = heat >= 0.5 * float(heat.max())
    names = {
        chess.FILE_NAMES[f] + chess.RANK_NAMES[7 - r]
        for r, f in zip(*np.nonzero(strong), strict=True)
    }
    names |= {result.move_uci[:2], result.move_uci[2:4]}
    return tuple(sorted(names))


def run(options: BusOptions, intrinsics: CameraIntrinsics) -> None:
    """Serve the vision routes until SIGINT/SIGTERM, told only the camera's intrinsics and the
    square size."""
    recording.init_recording(NAME)
    with Service(NAME, options) as service:
        handlers = LearnedVisionService(intrinsics, service.after_reply, OverlaySink(service))
        service.serve_route_per_cell(Routes.VISION_DETECT_MOVE, handlers.detect_move)
        service.serve_route_per_cell(Routes.VISION_READ_BOARD, handlers.read_board)
        service.serve_route_per_cell(Routes.VISION_CALIBRATE, handlers.calibrate)
        service.run()
    recording.close_recording()
