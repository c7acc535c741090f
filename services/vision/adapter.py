"""The vision service on the bus: detect move, read board, calibrate; logs to Rerun."""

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
from services.common import geometry as g
from services.common import image_codec, recording
from services.common.bus import BusOptions, Service
from services.common.refusal import Refused
from services.vision import inference
from services.vision.board_pose import BoardNotFound
from services.vision.calibration import Calibration, CalibrationError
from services.vision.config import VisionConfig
from services.vision.core import VisionCore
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


AnyResult = inference.MoveResult | LearnedMoveResult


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


def log_detection(heat: np.ndarray, outline: dict[str, np.ndarray], result: AnyResult) -> None:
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
    result: AnyResult,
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


class VisionService:
    """Handlers around one VisionCore per cell: a pool replica serves many boards, and each
    board has its own camera, calibration and last image."""

    def __init__(
        self,
        after_reply: Callable[[Callable[[], None]], None] | None = None,
        config: VisionConfig | None = None,
        overlay: OverlaySink | None = None,
    ) -> None:
        self.config = config or VisionConfig()
        """What vision knows before it sees an image (the cell's camera intrinsics)."""
        self.cores: dict[str, VisionCore] = {}
        self._outlines: dict[str, tuple[Calibration, dict[str, np.ndarray]]] = {}
        """Per cell: the calibration the recording's square outlines were last drawn for, and
        them."""
        self._last_after: dict[str, tuple[tuple[int, int, str, str], np.ndarray]] = {}
        """Per cell: the last detection's after-image, as sent and decoded. A game's next
        before-image is the same picture: it is recognised by its bytes, not decoded again."""
        self._after_reply = after_reply or (lambda work: work())
        """Where a detection's overlay is logged: `Service.after_reply`, once the reply has
        gone (it cost about 3 ms of the round trip), in order; at once without a service."""
        self._overlay = overlay
        """Where the detection's overlay goes as an image (a player's page), if anywhere."""

    def core(self, cell: str) -> VisionCore:
        """The cell's core (calibrated from its first image)."""
        core = self.cores.get(cell)
        if core is None:
            core = self.cores[cell] = VisionCore(self.config)
        return core

    def calibrate(self, msg: Image, cell: str) -> CalibrateReply:
        try:
            cal = self.core(cell).calibrate(image_codec.decode_gray(msg))
        except CalibrationError as exc:
            return CalibrateReply(ok=False, detail=str(exc))
        return CalibrateReply(
            ok=True,
            corners_px=tuple(float(v) + 0.5 for v in cal.corners_px.ravel()),
            reprojection_error_px=cal.edge_rms_px,
        )

    def detect_move(self, req: DetectMoveRequest, cell: str) -> DetectMoveReply:
        started = time.perf_counter()
        core = self.core(cell)
        last = self._last_after.pop(cell, None)
        before_px = (
            last[1]
            if last is not None and last[0] == _frame_key(req.image_before)
            else image_codec.decode_gray(req.image_before)
        )
        after_px = image_codec.decode_gray(req.image_after)
        try:
            result = core.detect_move(req.fen_before, before_px, after_px)
        except (CalibrationError, ValueError) as exc:
            raise Refused("no_board", str(exc)) from None
        self._last_after[cell] = (_frame_key(req.image_after), after_px)
        offsets: dict[str, tuple[float, float]] = {}
        if result.move_uci is not None:
            after = chess.Board(req.fen_before)
            after.push_uci(result.move_uci)
            offsets = core.off_centre_after(after.fen())
        ms = (time.perf_counter() - started) * 1e3
        if core.model is not None:
            cal, stamp_s = core.model.cal, req.image_after.stamp_s
            self._after_reply(
                lambda: record(cell, stamp_s, lambda: self._log(cell, core, cal, result))
            )
            sink = self._overlay
            if sink is not None and sink.wanted(cell):
                self._after_reply(
                    lambda: sink.put(
                        cell,
                        overlay_image(
                            after_px,
                            square_outlines_px(cal),
                            changed_squares(core.square_heat(result.change_map, cal), result),
                            result.move_uci,
                            stamp_s,
                        ),
                    )
                )
        return move_reply(result, ms, offsets)

    def read_board(self, req: ReadBoardRequest, cell: str) -> ReadBoardReply:
        started = time.perf_counter()
        try:
            placement, offsets = self.core(cell).read_board_offsets(
                image_codec.decode_gray(req.image)
            )
        except (CalibrationError, ValueError) as exc:
            raise Refused("no_board", str(exc)) from None
        mismatched: tuple[str, ...] = ()
        matches = None
        if req.expected_fen:
            mismatched = inference.mismatched_squares(placement, req.expected_fen)
            matches = not mismatched
        return ReadBoardReply(
            placement=placement,
            mismatched_squares=mismatched,
            matches_expected=matches,
            vision_ms=(time.perf_counter() - started) * 1e3,
            **off_centre_fields(offsets),
        )

    def _log(
        self, cell: str, core: VisionCore, cal: Calibration, result: inference.MoveResult
    ) -> None:
        """The classic core's square heat and outlines, drawn with the calibration the
        detection used (`cal`)."""
        drawn = self._outlines.get(cell)
        if drawn is None or drawn[0] is not cal:
            drawn = self._outlines[cell] = (cal, square_outlines_px(cal))
        log_detection(core.square_heat(result.change_map, cal), drawn[1], result)


class LearnedVisionService:
    """Handlers around one LearnedCore per cell (`--pipeline learned`): the same messages as
    VisionService, answered by the vision that learns each board from its first image of a
    known position, with the moved pieces' and a read board's off-centre offsets (the
    conductor's re-centring), and the same overlay in the recording and on a page."""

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
        try:
            read = core.read_board(image_codec.decode(req.image), req.expected_fen)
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


def _frame_key(msg: Image) -> tuple[int, int, str, str]:
    """What makes two Image messages the same picture (the stamp aside)."""
    return msg.width_px, msg.height_px, msg.encoding, msg.data_b64


def square_outlines_px(cal: Calibration) -> dict[str, np.ndarray]:
    """Each square's outline in camera pixels (Rerun's convention: pixel centres at +0.5)."""
    inverse = np.linalg.inv(cal.homography)
    out: dict[str, np.ndarray] = {}
    for f, file in enumerate(g.FILES):
        for r, rank in enumerate(g.RANKS):
            s = cal.grid.square_m
            x0, y0 = (f - 4) * s, (r - 4) * s
            xs = np.array([x0, x0 + s, x0 + s, x0, x0])
            ys = np.array([y0, y0, y0 + s, y0 + s, y0])
            u, v = cal.board_to_canonical(xs, ys)
            pts = np.stack([u, v, np.ones_like(u)])
            img = inverse @ pts
            out[file + rank] = (img[:2] / img[2]).T + 0.5
    return out


def changed_squares(heat: np.ndarray, result: AnyResult) -> tuple[str, ...]:
    """The squares vision saw change: the desync squares, or the move's squares and every
    square with at least half the strongest change."""
    if not result.move_uci:
        return result.desync_squares
    strong = heat >= 0.5 * float(heat.max())
    names = {g.FILES[f] + g.RANKS[7 - r] for r, f in zip(*np.nonzero(strong), strict=True)}
    names |= {result.move_uci[:2], result.move_uci[2:4]}
    return tuple(sorted(names))


def run(
    options: BusOptions, config: VisionConfig | None = None, learned: CameraIntrinsics | None = None
) -> None:
    """Serve the vision routes until SIGINT/SIGTERM: with today's pipeline, or with the
    learned one when `learned` gives the camera's intrinsics."""
    recording.init_recording(NAME)
    with Service(NAME, options) as service:
        handlers: VisionService | LearnedVisionService = (
            VisionService(service.after_reply, config, OverlaySink(service))
            if learned is None
            else LearnedVisionService(learned, service.after_reply, OverlaySink(service))
        )
        service.serve_route_per_cell(Routes.VISION_DETECT_MOVE, handlers.detect_move)
        service.serve_route_per_cell(Routes.VISION_READ_BOARD, handlers.read_board)
        service.serve_route_per_cell(Routes.VISION_CALIBRATE, handlers.calibrate)
        service.run()
    recording.close_recording()
