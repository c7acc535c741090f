"""The conductor's ports on the bus: robot (sim or hardware gateway), solver, planner, vision."""

from __future__ import annotations

import contextlib
import dataclasses
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import chess
import numpy as np
import rerun as rr
import zenoh

from schemas.codec import Message
from schemas.keys import Routes
from schemas.messages import (
    ArmId,
    ArmState,
    ArmTrajectory,
    BestMoveReply,
    BestMoveRequest,
    Color,
    DetectMoveReply,
    DetectMoveRequest,
    Empty,
    GameState,
    Image,
    MoveToPointCommand,
    OkReply,
    PiecePoses,
    PlanReply,
    PlanRequest,
    PlyRecord,
    ReadBoardReply,
    ReadBoardRequest,
    ReadyReply,
    ResetCommand,
    TeleportCommand,
    TrajectoryDone,
)
from services.common import image_codec, recording
from services.common.bus import LOST_CODES, BusError, Service
from services.conductor.ports import GameFault, ServiceLost
from services.conductor.safety import SafetyDriver

R = TypeVar("R", bound=Message)

SERVICE_NAME = "conductor"
CAMERA_ENTITY = "camera/image"
"""Every image the conductor sends to vision; the replay reads it back from here."""
PLY_ENTITY = "game/ply_record"
"""Each confirmed ply (number, UCI, SAN, FEN after, result so far), for the replay."""
COMPUTE_TIMEOUT_S = 15.0
"""Vision and planner answer in well under a second; a query to one that was killed while it
worked only ends by timing out, so this bounds what a crash costs before the retry."""
SOLVER_TIMEOUT_S = 15.0
"""The solver's own hang detection restarts the engine after movetime + 5 s, then retries."""
ARM_STATE_WAIT_S = 2.0
"""How long an arm's published state is waited for (a robot publishes it at a steady rate,
idle or not; one that publishes none is taken to be at rest)."""


@dataclass(frozen=True)
class EngineSettings:
    """Engine limits and strength per side."""

    movetime_s: float = 0.1
    skill_white: int | None = None
    skill_black: int | None = None
    seed: int | None = None
    """Seeds the weakened sides' move draws (the solver's seeded Skill Level)."""


class BusPorts:
    """Ports implemented with bus requests; every failure becomes a GameFault with a reason."""

    def __init__(
        self,
        service: Service,
        engine: EngineSettings,
        *,
        request_timeout_s: float = 30.0,
        retry_window_s: float = 60.0,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.service = service
        self.engine = engine
        self.timeout_s = request_timeout_s
        self.retry_window_s = retry_window_s
        self._sleep = sleep
        self.boot_id: str | None = None
        """The robot's boot id when the game last synchronised with it."""
        self.has_truth = True
        """False behind a hardware robot: no ground truth exists, so none is asked for."""
        self.retries: list[str] = []
        """One line per retried request since the caller last cleared it (for the report)."""
        self.stamp_s = 0.0
        """Robot time of the last image: what the game's next requests are about."""
        self._game_thread = threading.get_ident()
        """The thread that plays the game (made these ports)."""
        self.on_confirmed_image: Callable[[Image], None] | None = None
        """Told each ply's last image, the one its board was confirmed with (for a page)."""
        self.safety: SafetyDriver | None = None
        """The sim's workspace monitor and spectator (set by the session on a sim)."""

    def _ask(
        self,
        route: Routes,
        payload: Message,
        reply_type: type[R],
        *,
        timeout_s: float | None = None,
        arm: ArmId | None = None,
        stateful: bool = False,
    ) -> R:
        """One request. A service that does not answer (dead, restarting) is retried with
        bounded backoff — unless the request changes the robot (`stateful`): a restarted robot
        has lost its board, so the loop must re-synchronise instead (ServiceLost)."""
        deadline = time.monotonic() + self.retry_window_s
        delay = 0.5
        while True:
            try:
                reply = self.service.request(
                    route, payload, reply_type, timeout_s=timeout_s or self.timeout_s, arm=arm
                )
                if stateful and route is not Routes.ROBOT_READY:
                    # A robot restarted by its supervisor answers at once, on a fresh board:
                    # what it did for us is void if its boot id changed. A motion's reply says
                    # which robot moved; for the rest, ask.
                    if isinstance(reply, TrajectoryDone) and reply.boot_id:
                        self._same_robot(reply.boot_id)
                    else:
                        self.check_robot()
                return reply
            except BusError as exc:
                lost = exc.code in LOST_CODES
                if lost and stateful:
                    raise ServiceLost(f"{route.value.pattern}: {exc}") from None
                if (
                    not lost
                    or time.monotonic() + delay > deadline
                    or threading.get_ident() != self._game_thread
                ):
                    # Off the game's thread (work prepared ahead) nothing is retried: the ply
                    # redoes the request itself, with retries it reports.
                    raise GameFault(f"{route.value.pattern}: {exc}") from None
                self.retries.append(f"retried {route.value.pattern} after: {exc}")
                self._sleep(delay)
                delay = min(8.0, delay * 2)

    def notes(self) -> list[str]:
        """Retries since the last call (they go into the ply's faults)."""
        out, self.retries = self.retries, []
        return out

    def wait_ready(self, timeout_s: float) -> ReadyReply:
        """Poll the robot's ready route until it answers ready (bounded)."""
        deadline = time.monotonic() + timeout_s
        last = "no answer"
        while time.monotonic() < deadline:
            try:
                reply = self.service.request(Routes.ROBOT_READY, Empty(), ReadyReply, timeout_s=5.0)
                if reply.ready:
                    self.has_truth = reply.backend == "sim"
                    self.boot_id = reply.boot_id
                    return reply
                last = "robot answered not ready"
            except BusError as exc:
                last = str(exc)
            time.sleep(0.2)
        raise GameFault(f"robot not ready after {timeout_s:.0f} s: {last}")

    def check_robot(self) -> None:
        """ServiceLost when the robot restarted since the last synchronisation (its board, and
        any piece it held, are gone): the loop must re-synchronise before it acts."""
        reply = self._ask(Routes.ROBOT_READY, Empty(), ReadyReply, stateful=True)
        self._same_robot(reply.boot_id)

    def _same_robot(self, boot_id: str) -> None:
        if self.boot_id is not None and boot_id != self.boot_id:
            raise ServiceLost(f"the robot restarted (boot {self.boot_id[:8]} -> {boot_id[:8]})")

    def image(self) -> Image:
        reply = self._ask(Routes.ROBOT_IMAGE, Empty(), Image, stateful=True)
        self.stamp_s = reply.stamp_s
        return reply

    def teleport(self, piece: str, space: str) -> None:
        if self.safety is not None:
            self.safety.human_moved()
        self._ask(
            Routes.ROBOT_TELEPORT, TeleportCommand(piece=piece, space=space), OkReply, stateful=True
        )

    def arm_tip(self, arm: ArmId) -> tuple[float, float, float] | None:
        """The arm's tip (board frame, metres) as the robot publishes it, or None when no
        state comes within ARM_STATE_WAIT_S."""
        got: queue.Queue[ArmState] = queue.Queue(maxsize=1)

        def on_state(sample: zenoh.Sample) -> None:
            with contextlib.suppress(queue.Full):
                got.put_nowait(ArmState.from_wire(sample.payload.to_bytes()))

        sub = self.service.session.declare_subscriber(
            self.service.key(Routes.ARM_STATE, arm=arm), on_state
        )
        try:
            state = got.get(timeout=ARM_STATE_WAIT_S)
        except queue.Empty:
            return None
        finally:
            sub.undeclare()
        return state.x_m, state.y_m, state.z_m

    def move_to(self, arm: ArmId, xyz: tuple[float, float, float]) -> None:
        """A straight jerk-limited move of the arm's tip to a point (the robot times it)."""
        self._ask(
            Routes.ARM_MOVE_TO,
            MoveToPointCommand(arm=arm, x_m=xyz[0], y_m=xyz[1], z_m=xyz[2]),
            TrajectoryDone,
            arm=arm,
            timeout_s=self.timeout_s + 10.0,
            stateful=True,
        )

    def reset(self, fen: str) -> None:
        self._ask(Routes.ROBOT_RESET, ResetCommand(fen=fen), OkReply, stateful=True)

    def best_move(
        self, board: chess.Board, color: Color, movetime_s: float | None = None
    ) -> BestMoveReply:
        """The engine's move in `board`, given with the game's history (start + moves), by
        the engine the solver has for `color` (or its default one), in `movetime_s` (a
        clock's share) or the game's --movetime."""
        skill = self.engine.skill_white if color == "white" else self.engine.skill_black
        movetime_s = self.engine.movetime_s if movetime_s is None else movetime_s
        request = BestMoveRequest(
            fen=board.fen(),
            movetime_s=movetime_s,
            skill_level=skill,
            seed=self.engine.seed,
            start_fen=board.root().fen(),
            moves_uci=tuple(m.uci() for m in board.move_stack),
            side_engine=color,
            stamp_s=self.stamp_s,
        )
        return self._ask(
            Routes.SOLVER_BEST_MOVE,
            request,
            BestMoveReply,
            timeout_s=SOLVER_TIMEOUT_S + 2 * movetime_s,
        )

    def plan(self, request: PlanRequest) -> PlanReply:
        return self._ask(
            Routes.PLANNER_PLAN,
            dataclasses.replace(request, stamp_s=self.stamp_s),
            PlanReply,
            timeout_s=COMPUTE_TIMEOUT_S,
        )

    def execute(self, trajectory: ArmTrajectory) -> float:
        if self.safety is not None:
            self.safety.before_motion(trajectory)
        duration = trajectory.points[-1].t_s if trajectory.points else 0.0
        # Generous: a real-time robot takes the trajectory's duration plus settling.
        reply = self._ask(
            Routes.ARM_TRAJECTORY,
            trajectory,
            TrajectoryDone,
            arm=trajectory.arm,
            timeout_s=self.timeout_s + 3.0 * duration,
            stateful=True,
        )
        return reply.duration_s

    def detect(self, fen: str, before: Image, after: Image) -> DetectMoveReply:
        return self._ask(
            Routes.VISION_DETECT_MOVE,
            DetectMoveRequest(fen_before=fen, image_before=before, image_after=after),
            DetectMoveReply,
            timeout_s=COMPUTE_TIMEOUT_S,
        )

    def record_vision_inputs(self, fen: str, before: Image, after: Image) -> None:
        log_vision_input(before, "before", fen)
        log_vision_input(after, "after", fen)

    def read_board(
        self, image: Image, expected_fen: str | None, offsets_of: tuple[str, ...] | None = None
    ) -> ReadBoardReply:
        log_vision_input(image, "read", expected_fen or "")
        return self._ask(
            Routes.VISION_READ_BOARD,
            ReadBoardRequest(image=image, expected_fen=expected_fen, off_centre_squares=offsets_of),
            ReadBoardReply,
            timeout_s=COMPUTE_TIMEOUT_S,
        )

    def truth(self) -> PiecePoses | None:
        """Ground truth for the report, when a sim provides it (never on hardware)."""
        if not self.has_truth:
            return None
        try:
            return self.service.request(Routes.SIM_TRUTH, Empty(), PiecePoses, timeout_s=5.0)
        except BusError:
            return None

    def publish(self, state: GameState, image: Image | None) -> None:
        self.service.publish(Routes.GAME_STATE, state)
        if image is not None and self.on_confirmed_image is not None:
            self.on_confirmed_image(image)
        recording.set_sim_time(state.stamp_s)
        recording.set_ply(state.ply)
        recording.log(
            "game/move", rr.TextLog(f"{state.ply} {state.last_move_uci} {state.last_move_san}")
        )
        recording.log(
            "game/state",
            rr.TextLog(
                f"ply {state.ply}: {state.last_move_san} ({state.last_move_uci}) -> {state.fen}"
            ),
        )
        recording.log("game/ply", rr.Scalars(float(state.ply)))
        recording.log(
            PLY_ENTITY,
            rr.AnyValues(
                ply_number=state.ply,
                uci=state.last_move_uci,
                san=state.last_move_san,
                fen_after=state.fen,
                result=state.result or "*",
            ),
        )
        recording.note(
            SERVICE_NAME, f"ply {state.ply}: {state.last_move_san} ({state.last_move_uci})"
        )
        if recording.enabled():
            log_board(state.fen)
        # A ply is done: send it now, not at the next batch, so that a run killed right after
        # still has it in recording.rrd (plies can be shorter than the batch interval).
        recording.flush_soon()


def log_vision_input(image: Image, role: str, fen: str) -> None:
    """An image on its way to vision, at its sim time, tagged for replay: `role` before/after
    (a ply's move detection) or read (a whole-board read); `fen` the position it is read
    against."""
    if not recording.enabled():
        return
    global _last_png
    if _last_png is None or _last_png[0] is not image:
        _last_png = (image, recording.png(image_codec.decode(image)))
    recording.set_sim_time(image.stamp_s)
    recording.log(CAMERA_ENTITY, _last_png[1], rr.AnyValues(role=role, fen=fen))


_last_png: tuple[Image, rr.EncodedImage] | None = None
"""The last image sent to vision and its PNG: a ply's after-image is the next one's before."""


def log_board(fen: str) -> None:
    """The position as a diagram (`board`): squares, pieces as letters, white up the screen."""
    board = chess.Board(fen)
    centers, colors, labels = [], [], []
    for square, piece in board.piece_map().items():
        centers.append((chess.square_file(square) + 0.5, 7.5 - chess.square_rank(square)))
        colors.append((250, 250, 250) if piece.color == chess.WHITE else (20, 20, 20))
        labels.append(piece.symbol())
    recording.log(
        "board/pieces",
        rr.Points2D(centers, radii=0.33, colors=colors, labels=labels, show_labels=True),
    )


def log_board_squares() -> None:
    """The board diagram's 64 squares (an 8x8 image: one pixel a square) and their names."""
    squares = np.zeros((8, 8, 3), np.uint8)
    for f in range(8):
        for r in range(8):
            squares[7 - r, f] = (181, 136, 99) if (f + r) % 2 == 0 else (240, 217, 181)
    recording.log("board/squares", rr.Image(squares), static=True)
    recording.log(
        "board/names",
        rr.Points2D(
            [(f + 0.5, 8.3) for f in range(8)] + [(-0.3, 7.5 - r) for r in range(8)],
            radii=0.01,
            labels=list("abcdefgh") + [str(r + 1) for r in range(8)],
        ),
        static=True,
    )


def log_ply_row(row: PlyRecord) -> None:
    """A ply's faults and a detection that disagreed, in the text log."""
    for fault in row.faults:
        recording.note(SERVICE_NAME, f"ply {row.ply}: {fault}", level="WARN")
