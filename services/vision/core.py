"""The vision service's pure core: keeps the calibration, turns images into boards and moves.

Calibration is computed on request (calibrate) or from the first image, and every image is
checked against it: the board's corners are found again (cheap) and, when they moved more than
config.max_corner_drift_px, the calibration is recomputed from that image.
"""

from __future__ import annotations

import numpy as np

from services.common import pieces
from services.vision import calibration as calib
from services.vision import inference
from services.vision.config import VisionConfig
from services.vision.squares import BoardImage, PieceModel


class VisionCore:
    """Calibration state plus the three operations of the service."""

    def __init__(self, config: VisionConfig | None = None):
        self.config = config or VisionConfig()
        self.model: PieceModel | None = None
        self.recalibrations = 0
        """How many times an image forced a new calibration (for logs)."""
        self.last_after: BoardImage | None = None
        """The warped, normalized after-image of the last detect_move (for Rerun)."""
        self._last_after_gray: np.ndarray | None = None
        """The raw after-image of the last detect_move: a game's next before-image is the same
        picture, so its board image (and the fits cached on it) are used again."""
        self._heat_boxes: (
            tuple[calib.Calibration, list[tuple[int, int, int, int, int, int]]] | None
        ) = None
        """The calibration `square_heat` last ran with, and each square's pixel box in it."""

    def calibrate(self, gray: np.ndarray) -> calib.Calibration:
        """Find the board in this image and rebuild the piece model; CalibrationError if not."""
        cal = calib.calibrate(gray, self.config)
        self.model = PieceModel(cal, self.config)
        self.model.prepare()
        return cal

    def board_image(self, gray: np.ndarray) -> BoardImage:
        """Check the calibration on this image (recalibrating if the board moved), warp and
        normalize it."""
        if self.model is None or self.model.cal.image_shape != gray.shape:
            self.calibrate(gray)
        else:
            try:
                drift = calib.corner_drift_px(gray, self.model.cal)
            except calib.CalibrationError:
                drift = 0.0  # board partly hidden (an arm?): keep the last good calibration
            if drift > self.config.max_corner_drift_px:
                self.calibrate(gray)
                self.recalibrations += 1
        assert self.model is not None
        return BoardImage.from_canonical(self.model, calib.warp(gray, self.model.cal))

    def detect_move(
        self, fen_before: str, before: np.ndarray, after: np.ndarray
    ) -> inference.MoveResult:
        """The legal move between two images, or a desync."""
        previous = self.last_after
        if (
            previous is not None
            and self._last_after_gray is not None
            and self.model is previous.model
            and np.array_equal(before, self._last_after_gray)
        ):
            before_img = previous
        else:
            before_img = self.board_image(before)
        self.last_after = self.board_image(after)
        self._last_after_gray = after.copy()
        return inference.detect_move(fen_before, before_img, self.last_after)

    def square_heat(
        self, change_map: np.ndarray, cal: calib.Calibration | None = None
    ) -> np.ndarray:
        """8x8 mean change per square (row 0 = rank 8, column 0 = file a): the paper's
        discretised difference image, generalised. `cal`: the calibration the change map was
        warped with (default: the current one)."""
        if cal is None:
            assert self.model is not None
            cal = self.model.cal
        if self._heat_boxes is None or self._heat_boxes[0] is not cal:
            # The squares' pixel boxes depend on the calibration only: computed once for it.
            boxes: list[tuple[int, int, int, int, int, int]] = []
            for r in range(8):
                for f in range(8):
                    s = cal.grid.square_m
                    x0, y0 = (f - 4) * s, (3 - r) * s
                    a = cal.board_to_canonical(np.array(x0), np.array(y0 + s))
                    b = cal.board_to_canonical(np.array(x0 + s), np.array(y0))
                    boxes.append(
                        (
                            r,
                            f,
                            int(a[1].item()),
                            int(b[1].item()),
                            int(a[0].item()),
                            int(b[0].item()),
                        )
                    )
            self._heat_boxes = (cal, boxes)
        heat = np.zeros((8, 8), np.float32)
        for r, f, top, bottom, left, right in self._heat_boxes[1]:
            patch = change_map[top:bottom, left:right]
            heat[r, f] = float(patch.mean()) if patch.size else 0.0
        return heat

    def read_board(self, gray: np.ndarray) -> str:
        """FEN placement field seen in one image."""
        return self.read_board_offsets(gray)[0]

    def read_board_offsets(self, gray: np.ndarray) -> tuple[str, dict[str, tuple[float, float]]]:
        """FEN placement field seen in one image, and the off-centre pieces' offsets."""
        img = self.board_image(gray)
        placement = inference.read_placement(img)
        return pieces.placement_fen(placement), inference.off_centre(img, placement)

    def off_centre_after(self, fen_after: str) -> dict[str, tuple[float, float]]:
        """Offsets of the off-centre pieces in the last after-image, read as `fen_after`."""
        assert self.last_after is not None
        return inference.off_centre(self.last_after, pieces.placement_of(fen_after))
