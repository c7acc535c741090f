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
from services.common import recording
from services.common.bus import BusOptions, RequestRefused, Service
from services.vision import inference
from services.vision.calibration import CalibrationError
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
        img = img @ np.array([0.299, 0.587, 0.114], np.float32)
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
        import rerun as rr

        model = self.core.model
        if model is None:
            return
        recording.log("vision/heatmap", rr.Tensor(result.change_map))
        recording.log("vision/square_heat", rr.Tensor(self.core.square_heat(result.change_map),
                                                       dim_names=("rank", "file")))
        if self.core.last_after is not None:
            warped = np.clip(self.core.last_after.canonical, 0, 255).astype(np.uint8)
            recording.log("vision/warped", rr.Image(warped))
        text = (f"{result.move_uci} ({result.confidence:.2f}), runner-up "
                f"{result.runner_up_uci}" if result.move_uci else
                f"desync {', '.join(result.desync_squares)}: {result.reason}")
        recording.log("vision/detect_move", rr.TextLog(text))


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
