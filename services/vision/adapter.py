"""The vision service on the bus: detect move, read board, calibrate; logs to Rerun."""

from __future__ import annotations

import base64
import math
import time
from typing import Any

import chess
import numpy as np

from schemas.keys import Routes
from schemas.messages import (
    CalibrateReply,
    DetectMoveReply,
    DetectMoveRequest,
    Image,
    ReadBoardReply,
    ReadBoardRequest,
)
from services.common import geometry as g
from services.common import recording
from services.common.bus import BusOptions, RequestRefused, Service
from services.common.gray import luma
from services.vision import inference
from services.vision.calibration import Calibration, CalibrationError
from services.vision.core import VisionCore

NAME = "vision"


def decode_image(msg: Image) -> np.ndarray:
    """An Image message as a gray uint8 array (rgb8 is converted)."""
    raw = np.frombuffer(base64.b64decode(msg.data_b64), np.uint8)
    channels = 3 if msg.encoding == "rgb8" else 1
    if raw.size != msg.width_px * msg.height_px * channels:
        raise RequestRefused("bad_image", f"image has {raw.size} bytes, want "
                             f"{msg.width_px}x{msg.height_px}x{channels}")
    img = raw.reshape(msg.height_px, msg.width_px, channels).astype(np.float32)
    if channels == 3:
        img = luma(img)
    return np.clip(np.rint(img.reshape(msg.height_px, msg.width_px)), 0, 255).astype(np.uint8)


def off_centre_fields(offsets: dict[str, tuple[float, float]]) -> dict[str, Any]:
    """The off_centre_mm / off_centre_xy_m reply fields of measured offsets."""
    return {"off_centre_mm": {sq: round(math.hypot(dx, dy) * 1e3, 2)
                              for sq, (dx, dy) in offsets.items()},
            "off_centre_xy_m": {sq: (round(dx, 5), round(dy, 5))
                                for sq, (dx, dy) in offsets.items()}}


class VisionService:
    """Handlers around a VisionCore."""

    def __init__(self, core: VisionCore | None = None):
        self.core = core or VisionCore()
        self._outlines: tuple[Calibration, dict[str, np.ndarray]] | None = None
        """The calibration the recording's square outlines were last drawn for, and them."""

    def calibrate(self, msg: Image) -> CalibrateReply:
        try:
            cal = self.core.calibrate(decode_image(msg))
        except CalibrationError as exc:
            return CalibrateReply(ok=False, detail=str(exc))
        return CalibrateReply(ok=True, corners_px=tuple(float(v) + 0.5
                                                        for v in cal.corners_px.ravel()),
                              reprojection_error_px=cal.edge_rms_px)

    def detect_move(self, req: DetectMoveRequest) -> DetectMoveReply:
        started = time.perf_counter()
        try:
            result = self.core.detect_move(req.fen_before, decode_image(req.image_before),
                                           decode_image(req.image_after))
        except (CalibrationError, ValueError) as exc:
            raise RequestRefused("no_board", str(exc)) from None
        offsets: dict[str, tuple[float, float]] = {}
        if result.move_uci is not None:
            after = chess.Board(req.fen_before)
            after.push_uci(result.move_uci)
            offsets = self.core.off_centre_after(after.fen())
        ms = (time.perf_counter() - started) * 1e3
        if recording.enabled():
            recording.set_sim_time(req.image_after.stamp_s)
            self._log(result)
        return DetectMoveReply(move_uci=result.move_uci, confidence=result.confidence,
                               runner_up_uci=result.runner_up_uci,
                               runner_up_confidence=result.runner_up_confidence,
                               desync_squares=result.desync_squares, reason=result.reason,
                               vision_ms=ms, **off_centre_fields(offsets))

    def read_board(self, req: ReadBoardRequest) -> ReadBoardReply:
        started = time.perf_counter()
        try:
            placement, offsets = self.core.read_board_offsets(decode_image(req.image))
        except (CalibrationError, ValueError) as exc:
            raise RequestRefused("no_board", str(exc)) from None
        mismatched: tuple[str, ...] = ()
        matches = None
        if req.expected_fen:
            mismatched = inference.mismatched_squares(placement, req.expected_fen)
            matches = not mismatched
        return ReadBoardReply(placement=placement, mismatched_squares=mismatched,
                              matches_expected=matches,
                              vision_ms=(time.perf_counter() - started) * 1e3,
                              **off_centre_fields(offsets))

    def _log(self, result: inference.MoveResult) -> None:
        """Vision's view on the camera image (`camera/image/changed`, `camera/image/move`)
        and the per-square change (`vision/square_heat`), at the after-image's sim time."""
        import rerun as rr

        model = self.core.model
        if model is None:
            return
        heat = self.core.square_heat(result.change_map)
        recording.log("vision/square_heat", rr.Tensor(heat, dim_names=("rank", "file")))
        if self._outlines is None or self._outlines[0] is not model.cal:
            self._outlines = (model.cal, square_outlines_px(model.cal))
        outline = self._outlines[1]
        changed = changed_squares(heat, result)
        recording.log("camera/image/changed", rr.LineStrips2D(
            [outline[sq] for sq in changed], colors=(255, 200, 0), radii=0.6,
            labels=list(changed)))
        if result.move_uci:
            a, b = result.move_uci[:2], result.move_uci[2:4]
            ca, cb = outline[a][:4].mean(axis=0), outline[b][:4].mean(axis=0)
            recording.log("camera/image/move", rr.Arrows2D(
                origins=[ca], vectors=[cb - ca], colors=(40, 220, 40), radii=1.0,
                labels=[f"{result.move_uci} ({result.confidence:.2f})"]))
        else:
            recording.log("camera/image/move", rr.Clear(recursive=False))
        text = (f"{result.move_uci} ({result.confidence:.2f}), runner-up "
                f"{result.runner_up_uci}" if result.move_uci else
                f"desync {', '.join(result.desync_squares)}: {result.reason}")
        recording.note(NAME, text, level="INFO" if result.move_uci else "WARN")


def square_outlines_px(cal: Calibration) -> dict[str, np.ndarray]:
    """Each square's outline in camera pixels (Rerun's convention: pixel centres at +0.5)."""
    inverse = np.linalg.inv(cal.homography)
    out: dict[str, np.ndarray] = {}
    for f, file in enumerate(g.FILES):
        for r, rank in enumerate(g.RANKS):
            x0, y0 = (f - 4) * g.SQUARE_M, (r - 4) * g.SQUARE_M
            xs = np.array([x0, x0 + g.SQUARE_M, x0 + g.SQUARE_M, x0, x0])
            ys = np.array([y0, y0, y0 + g.SQUARE_M, y0 + g.SQUARE_M, y0])
            u, v = cal.board_to_canonical(xs, ys)
            pts = np.stack([u, v, np.ones_like(u)])
            img = inverse @ pts
            out[file + rank] = (img[:2] / img[2]).T + 0.5
    return out


def changed_squares(heat: np.ndarray, result: inference.MoveResult) -> tuple[str, ...]:
    """The squares vision saw change: the desync squares, or the move's squares and every
    square with at least half the strongest change."""
    if not result.move_uci:
        return result.desync_squares
    strong = heat >= 0.5 * float(heat.max())
    names = {g.FILES[f] + g.RANKS[7 - r] for r, f in zip(*np.nonzero(strong), strict=True)}
    names |= {result.move_uci[:2], result.move_uci[2:4]}
    return tuple(sorted(names))


def run(options: BusOptions) -> None:
    """Serve the vision routes until SIGINT/SIGTERM."""
    recording.init_recording(NAME)
    handlers = VisionService()
    with Service(NAME, options) as service:
        service.serve_route(Routes.VISION_DETECT_MOVE, handlers.detect_move)
        service.serve_route(Routes.VISION_READ_BOARD, handlers.read_board)
        service.serve_route(Routes.VISION_CALIBRATE, handlers.calibrate)
        service.run()
    recording.close_recording()
