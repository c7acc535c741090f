"""The vision service over a real bus: calibrate, detect a move, read a board."""

from __future__ import annotations

import base64

import chess
import numpy as np

from schemas.keys import Routes, build
from schemas.messages import (
    CalibrateReply,
    DetectMoveReply,
    DetectMoveRequest,
    Image,
    ReadBoardReply,
    ReadBoardRequest,
)
from services.common.bus import BusOptions, client_session, request
from tests.vision_scenes import make_world


def _image(a: np.ndarray) -> Image:
    return Image(
        width_px=a.shape[1],
        height_px=a.shape[0],
        encoding="mono8",
        stamp_s=0.0,
        data_b64=base64.b64encode(a.tobytes()).decode(),
    )


def test_service_answers(start_service, bus_options: BusOptions) -> None:  # type: ignore[no-untyped-def]
    """Calibrate finds the chequer at once but its corners only once a known position has
    told vision which corner is a1; then moves and a board are read."""
    start_service("vision")
    world = make_world(False)
    world.reset(chess.STARTING_FEN)
    before = world.render()
    world.teleport("whitepawn5", "e4")
    after = world.render()
    world.teleport("blackknight2", "f6")
    after_reply = world.render()
    with client_session(bus_options) as s:
        cal = request(
            s, build(Routes.VISION_CALIBRATE), _image(before), CalibrateReply, timeout_s=20
        )
        assert cal.ok and cal.corners_px == () and "chequer corners found" in cal.detail
        rep = request(
            s,
            build(Routes.VISION_DETECT_MOVE),
            DetectMoveRequest(
                fen_before=chess.STARTING_FEN,
                image_before=_image(before),
                image_after=_image(after),
            ),
            DetectMoveReply,
            timeout_s=20,
        )
        assert rep.move_uci == "e2e4"
        cal = request(
            s, build(Routes.VISION_CALIBRATE), _image(before), CalibrateReply, timeout_s=20
        )
        assert cal.ok and len(cal.corners_px) == 8
        # The next ply (its before-image the last after-image), and a ply again from images
        # sent before.
        fen_e4 = "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR b KQkq - 0 1"
        for fen, first, second, want in (
            (fen_e4, after, after_reply, "g8f6"),
            (chess.STARTING_FEN, before, after, "e2e4"),
        ):
            rep = request(
                s,
                build(Routes.VISION_DETECT_MOVE),
                DetectMoveRequest(
                    fen_before=fen, image_before=_image(first), image_after=_image(second)
                ),
                DetectMoveReply,
                timeout_s=20,
            )
            assert rep.move_uci == want, rep.reason
        board = request(
            s,
            build(Routes.VISION_READ_BOARD),
            ReadBoardRequest(image=_image(after), expected_fen=chess.STARTING_FEN),
            ReadBoardReply,
            timeout_s=20,
        )
        assert board.placement == "rnbqkbnr/pppppppp/8/8/4P3/8/PPPP1PPP/RNBQKBNR"
        assert board.mismatched_squares == ("e2", "e4") and board.matches_expected is False


def test_sim_service_renders_with_noise_and_lighting_by_default() -> None:
    """The sim service's default camera adds sensor noise and lighting change, so --seed
    changes its images; --noise-std 0 --lighting-jitter 0 gives clean, repeatable frames."""
    from services.sim.__main__ import camera_from_args, parse_args
    from services.sim.world import SimConfig, World

    def frames(argv: list[str]) -> list[np.ndarray]:
        args, cell = parse_args(argv)
        world = World(SimConfig(cell=cell, camera=camera_from_args(args, cell), seed=args.seed))
        try:
            world.reset(chess.STARTING_FEN)
            return [world.render(), world.render()]
        finally:
            world.close()

    one, two = frames(["--seed", "1"]), frames(["--seed", "2"])
    assert not np.array_equal(one[0], two[0])
    assert not np.array_equal(one[0], one[1])
    assert np.array_equal(one[0], frames(["--seed", "1"])[0])
    diff = one[0].astype(np.float64) - one[1].astype(np.float64)
    assert 1.0 < float(np.std(diff - np.mean(diff))) < 10.0
    clean = frames(["--seed", "1", "--noise-std", "0", "--lighting-jitter", "0"])
    assert np.array_equal(clean[0], clean[1])
    assert np.array_equal(
        clean[0], frames(["--seed", "2", "--noise-std", "0", "--lighting-jitter", "0"])[0]
    )
