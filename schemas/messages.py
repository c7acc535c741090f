"""Every message the services exchange. Units are in field names; frames per ARCHITECTURE.md.

Board frame: origin at the centre of the board surface, x toward the h-file, y toward rank 8,
z up, metres and radians. Times are simulated (or robot) seconds unless a name says `wall`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

from schemas.codec import Message

Color = Literal["white", "black"]
ArmId = Literal["w", "b"]
Actor = Literal["robot", "human"]
"""What moves for a side: the robot's arm (engine or PGN moves), or a person."""
COLORS: tuple[Color, ...] = get_args(Color)
ARMS: tuple[ArmId, ...] = get_args(ArmId)
PieceType = Literal["pawn", "knight", "bishop", "rook", "queen", "king"]
ImageEncoding = Literal["mono8", "rgb8"]


# --- generic replies -------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ErrorReply(Message):
    """A request was refused or failed; nothing was changed by it."""

    KIND = "error"
    code: str
    """Machine-readable reason, e.g. `invalid_fen`, `unknown_piece`, `unreachable`, `timeout`."""
    message: str
    """Human-readable reason that names what was wrong."""
    service: str = ""
    """The service that produced the error."""


@dataclass(frozen=True, kw_only=True)
class Progress(Message):
    """An interim reply: the request is under way. A replier sends it while it works on a long
    request (a robot's reset, step after step); the requester waits for the reply, or for the
    next progress, at least `next_reply_within_s` more (docs/BUS_WIRE.md, "Deadlines")."""

    KIND = "progress"
    next_reply_within_s: float
    """The replier's bound on the time until its next reply (this kind or the answer), s."""
    detail: str = ""
    """What it is doing, for logs (the step it starts)."""
    service: str = ""
    """The service that is working on the request."""


@dataclass(frozen=True, kw_only=True)
class OkReply(Message):
    """A command was carried out."""

    KIND = "ok"
    detail: str = ""
    """What was done, for logs."""
    stamp_s: float = 0.0
    """Robot time when it was done."""


@dataclass(frozen=True, kw_only=True)
class Empty(Message):
    """A request with no parameters (ready?, image?)."""

    KIND = "empty"


# --- chess -----------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class MoveAnatomy:
    """What a physical board needs to know about one legal move."""

    uci: str
    """The move in UCI (e2e4, e7e8q, e1g1)."""
    san: str
    """The move in SAN, in the position before it."""
    color: Color
    """Side that moves."""
    piece: PieceType
    """Type of the moving piece (before promotion)."""
    from_square: str
    """Square the moving piece leaves."""
    to_square: str
    """Square the moving piece lands on."""
    captured_piece: PieceType | None = None
    """Type of the captured piece, if any."""
    captured_square: str | None = None
    """Where the captured piece stands (differs from to_square for en passant)."""
    rook_from_square: str | None = None
    """Castling: the rook's start square."""
    rook_to_square: str | None = None
    """Castling: the rook's end square."""
    promotion: PieceType | None = None
    """Promotion: the new piece's type."""


@dataclass(frozen=True, kw_only=True)
class BestMoveRequest(Message):
    """Ask the solver for a move. Exactly one limit applies; the first set of time, depth, nodes."""

    KIND = "best_move_request"
    fen: str
    """Position to search."""
    movetime_s: float | None = None
    """Search time limit."""
    depth: int | None = None
    """Search depth limit, plies."""
    nodes: int | None = None
    """Search node limit."""
    skill_level: int | None = None
    """Stockfish Skill Level 0..20 (None: full strength)."""
    elo: int | None = None
    """UCI_Elo (with UCI_LimitStrength); overrides skill_level."""
    seed: int | None = None
    """With skill_level < 20: draw the weakened move from this seed (reproducible) instead of
    Stockfish's clock-seeded Skill Level."""
    start_fen: str | None = None
    """With moves_uci: the game's start position; the engine is given start + moves, so that
    repetitions and the fifty-move count are its to see. `fen` must be where they lead."""
    moves_uci: tuple[str, ...] = ()
    """The game's moves from start_fen to `fen`."""
    side_engine: Color | None = None
    """Use the engine the solver was given for this side (--engine-white/--engine-black);
    None, or a side without its own: the default engine."""
    stamp_s: float = 0.0
    """Robot time of the position asked about (places the solver's log on the sim timeline)."""


@dataclass(frozen=True, kw_only=True)
class BestMoveReply(Message):
    """The engine's move, with everything the planner needs."""

    KIND = "best_move_reply"
    move: MoveAnatomy
    """The chosen move."""
    score_cp: int | None = None
    """Score for the side to move in centipawns (None when a mate score is given)."""
    mate_in: int | None = None
    """Mate in this many moves (negative: being mated)."""
    pv_uci: tuple[str, ...] = ()
    """Principal variation, starting with the move."""
    engine_ms: float = 0.0
    """Wall time the engine spent."""
    engine_name: str = ""
    """The engine's UCI `id name`."""
    skill_emulated: bool = False
    """True when the engine has no Skill Level option and the solver weakened it itself
    (Stockfish's rule over a MultiPV search)."""


@dataclass(frozen=True, kw_only=True)
class GameState(Message):
    """Published by the conductor after every ply."""

    KIND = "game_state"
    fen: str
    """Position after the ply."""
    ply: int
    """Plies played so far."""
    last_move_uci: str | None = None
    """The ply's move."""
    last_move_san: str | None = None
    """The ply's move in SAN."""
    result: str = "*"
    """PGN result."""
    termination: str | None = None
    """Why the game ended, when it has."""
    stamp_s: float = 0.0
    """Robot time at the end of the ply."""


Activity = Literal[
    "starting", "thinking", "moving", "verifying", "waiting_for_you", "halted", "over"
]
"""What the robot side is doing: its engine thinks, an arm (or the hand) moves, vision checks
the board, it waits for the human's move, it stopped on a fault, or the game is over."""
PlanPart = Literal["whole", "victim", "rest"]
"""Which part of a move a plan carries out (PlanRequest.part)."""

HumanActionKind = Literal["move", "draw_claim", "draw_offer", "resign"]


@dataclass(frozen=True, kw_only=True)
class GameView(Message):
    """What a player's page shows, published by the conductor whenever it changes: only
    positions vision has confirmed, never a move still being carried out."""

    KIND = "game_view"
    game_id: str
    """This game (a resumed game keeps it); an action for another game is stale."""
    seq: int
    """Counts this game's views up, across a resumed conductor too: a page keeps the newest."""
    fen: str
    """The confirmed position."""
    ply: int
    """Plies confirmed so far; an action names the ply it was made at."""
    white: Actor
    black: Actor
    start_fen: str
    """Where the game started (the SAN list is read from it)."""
    san_moves: tuple[str, ...] = ()
    """Every confirmed move in SAN."""
    last_move_uci: str | None = None
    check_square: str | None = None
    """The king in check, when the side to move is in check."""
    legal_moves_uci: tuple[str, ...] = ()
    """The legal moves while a human is to move (empty otherwise)."""
    activity: Activity = "starting"
    detail: str = ""
    """A line about the activity: the robot's move being made, a fault, why the game ended."""
    engines: dict[str, str] = field(default_factory=dict)
    """Robot colour -> its engine and strength, as the PGN names it."""
    time_control: dict[str, str] = field(default_factory=dict)
    """Colour -> `BASE+INC`, for the sides with a clock."""
    clocks_s: dict[str, float] = field(default_factory=dict)
    """Colour -> what its clock held when this view was made."""
    clock_running: Color | None = None
    """The colour whose clock runs from this view's `wall_time_s` on."""
    draw_offer: str = ""
    """A draw offer standing, or the robot's answer to the last one."""
    result: str = "*"
    termination_text: str = ""
    wall_time_s: float = 0.0
    """Unix wall time when the view was made (a page runs the clock from it)."""


@dataclass(frozen=True, kw_only=True)
class HumanAction(Message):
    """A human's action from a page: the same as a typed line, checked by the conductor the
    same way; refused (ErrorReply, with the reason) or accepted (OkReply)."""

    KIND = "human_action"
    game_id: str
    """The game the page shows (GameView.game_id)."""
    ply: int
    """The ply the page showed (GameView.ply): the move is for the position after it."""
    action: HumanActionKind
    move: str = ""
    """UCI (e7e8q) or SAN (e8=Q): the move; with draw_claim or draw_offer, the move it is
    made with (empty: a claim in the position as it stands)."""


# --- robot: sim or hardware ------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ReadyReply(Message):
    """The robot's answer to `ready?`."""

    KIND = "ready_reply"
    ready: bool
    """True when it accepts commands."""
    backend: Literal["sim", "hardware"]
    """What stands behind the robot keys."""
    stamp_s: float = 0.0
    """Robot time now."""
    boot_id: str = ""
    """Changes whenever the robot process restarts (its board may then be gone)."""


@dataclass(frozen=True, kw_only=True)
class Image(Message):
    """One camera frame, row-major, row 0 at the top (rank 8 at the top, file a on the left)."""

    KIND = "image"
    width_px: int
    """Columns."""
    height_px: int
    """Rows."""
    encoding: ImageEncoding
    """mono8: one byte a pixel; rgb8: three."""
    stamp_s: float
    """Robot time the frame shows."""
    data_b64: str
    """Pixels, base64 of the raw bytes."""


@dataclass(frozen=True, kw_only=True)
class TeleportCommand(Message):
    """Move a piece without the arms (the human's hand, set-up)."""

    KIND = "teleport"
    piece: str
    """Piece name per ARCHITECTURE.md (`whitepawn5`, `blackqueen2`)."""
    space: str
    """A square `a1`..`h8`, `off` for the next free tray slot, or `reserve` (a reserve piece
    back to its own reserve slot)."""


@dataclass(frozen=True, kw_only=True)
class ResetCommand(Message):
    """Place the pieces of a position (start set first, then the reserve); arms to rest."""

    KIND = "reset"
    fen: str
    """Position to set up; only the placement field is used."""


@dataclass(frozen=True, kw_only=True)
class TrajectoryPoint:
    """One sample of an arm trajectory, in Cartesian and joint space (IK already done)."""

    t_s: float
    """Time from the start of the trajectory."""
    x_m: float
    """Magnet tip x, board frame."""
    y_m: float
    """Magnet tip y, board frame."""
    z_m: float
    """Magnet tip z, board frame."""
    shoulder_rad: float
    """Shoulder joint angle."""
    elbow_rad: float
    """Elbow joint angle."""
    quill_m: float
    """Prismatic quill extension (tip height above the board surface)."""


@dataclass(frozen=True, kw_only=True)
class MagnetEvent:
    """Switch the magnet at a time within the trajectory (the arm is at rest there)."""

    t_s: float
    """Time from the start of the trajectory."""
    on: bool
    """True: grip; False: release."""


@dataclass(frozen=True, kw_only=True)
class ArmTrajectory(Message):
    """Time-stamped setpoints for one arm, sampled at a fixed rate, with magnet switches."""

    KIND = "arm_trajectory"
    arm: ArmId
    """Which arm."""
    sample_period_s: float
    """Spacing of the points."""
    points: Sequence[TrajectoryPoint]
    """Setpoints, t_s increasing from 0: a tuple, or `schemas.codec.Records` when decoded
    from a binary frame or built from arrays (its `column()` reads a field without building
    the points)."""
    magnet_events: tuple[MagnetEvent, ...] = ()
    """Magnet switches, t_s increasing."""


@dataclass(frozen=True, kw_only=True)
class TrajectoryDone(Message):
    """Reply when an arm has finished a trajectory or a move-to-point."""

    KIND = "trajectory_done"
    arm: ArmId
    """Which arm."""
    duration_s: float
    """Robot time the motion took."""
    stamp_s: float
    """Robot time at the end."""
    final_x_m: float
    """Tip x at the end."""
    final_y_m: float
    """Tip y at the end."""
    final_z_m: float
    """Tip z at the end."""
    boot_id: str = ""
    """The robot's boot id (as ReadyReply gives it): the requester sees in the reply itself
    whether the robot that moved is the one it synchronised with. Empty: not said (the
    requester asks ready)."""


@dataclass(frozen=True, kw_only=True)
class MoveToPointCommand(Message):
    """Move the magnet tip to a point along a jerk-limited straight line (UDP `a`)."""

    KIND = "move_to_point"
    arm: ArmId
    """Which arm."""
    x_m: float
    """Target x, board frame."""
    y_m: float
    """Target y, board frame."""
    z_m: float
    """Target z, board frame (>= 0: above the board surface)."""


@dataclass(frozen=True, kw_only=True)
class MagnetCommand(Message):
    """Switch an arm's electromagnet (UDP `m`)."""

    KIND = "magnet"
    arm: ArmId
    """Which arm."""
    on: bool
    """True: grip the piece under the magnet; False: release."""


@dataclass(frozen=True, kw_only=True)
class HaltCommand(Message):
    """Halt every arm, or let them go on (UDP `h`, tagged dialect). Served at once, even while
    a motion runs: a halt that waited for the motion to end would be none."""

    KIND = "halt"
    halt: bool
    """True: every arm makes a controlled stop along its path and stands, magnets as they are;
    False: the arms go on from where they stopped."""
    reason: str = ""
    """Why, for logs (e.g. the monitor that saw an intrusion)."""


@dataclass(frozen=True, kw_only=True)
class ArmState(Message):
    """Published by the robot at a fixed rate, and returned by state queries."""

    KIND = "arm_state"
    arm: ArmId
    """Which arm."""
    stamp_s: float
    """Robot time."""
    x_m: float
    """Tip x, board frame."""
    y_m: float
    """Tip y, board frame."""
    z_m: float
    """Tip z, board frame."""
    shoulder_rad: float
    """Shoulder joint angle."""
    elbow_rad: float
    """Elbow joint angle."""
    quill_m: float
    """Quill extension."""
    magnet_on: bool
    """Magnet state."""
    holding: str | None = None
    """Piece under the magnet (sim only; None on hardware)."""
    busy: bool = False
    """True while executing a motion."""


@dataclass(frozen=True, kw_only=True)
class PiecePose:
    """Ground truth of one piece (sim only: reports and tests, never game decisions)."""

    piece: str
    """Piece name."""
    x_m: float
    """Base centre x."""
    y_m: float
    """Base centre y."""
    z_m: float
    """Base z (0 when standing on the board)."""
    tilt_rad: float
    """Angle between the piece's axis and vertical."""
    square: str | None = None
    """Square whose area holds the base centre, if any."""


@dataclass(frozen=True, kw_only=True)
class PiecePoses(Message):
    """Ground truth of every piece (sim only)."""

    KIND = "piece_poses"
    stamp_s: float
    """Sim time."""
    poses: tuple[PiecePose, ...]
    """Every piece, on or off the board."""


FaultKind = Literal[
    "nudge",
    "drop_next_carry",
    "place_between",
    "jam",
    "clear",
    "intrusion",
    "camera_loss",
    "early_hand",
    "early_move",
]


@dataclass(frozen=True, kw_only=True)
class FaultCommand(Message):
    """Inject a physical fault into the sim (sim only: tests and the soak bench).

    nudge: push `piece` by (dx_m, dy_m) on the surface, now. drop_next_carry: during the next
    trajectory, release the magnet `drop_after_s` after it gripped. place_between: the next
    teleport of `piece` (a human hand) puts it down at (x_m, y_m) instead of its space.
    jam: `arm`'s shoulder loses its drive (a blocked arm). clear: every fault is undone.
    intrusion: during the next trajectory, `delay_s` after it starts, a spectator's hand
    reaches toward `square` and out again, moving nothing (`--intrusions`). camera_loss: the
    workspace monitor's frames stop for `duration_s` of sim time, from `delay_s` into the next
    trajectory. early_hand: the early mover (`--human-early`): during the next trajectory,
    `delay_s` after it starts, the human's hand reaches from their side of the board (`arm`:
    the human's colour's arm, w for white's side) toward `square`, for their next move, before
    the robot has finished; it waits while the robot stands in its way and withdraws.
    early_move: the early mover who moves a piece: during the next trajectory, `delay_s` in,
    a person's hand carries `piece` to `square` before the robot has finished.
    """

    KIND = "fault"
    fault: FaultKind
    """Which fault (not `kind`: that key names the message type on the wire)."""
    piece: str = ""
    """nudge, place_between, early_move: the piece."""
    dx_m: float = 0.0
    """nudge: shift x."""
    dy_m: float = 0.0
    """nudge: shift y."""
    drop_after_s: float = 0.1
    """drop_next_carry: seconds after the grip."""
    x_m: float = 0.0
    """place_between: base centre x."""
    y_m: float = 0.0
    """place_between: base centre y."""
    arm: ArmId | None = None
    """jam: the arm; drop_next_carry: the arm (None: whichever moves next); early_hand: the
    side the human's hand comes from (their colour's arm's)."""
    square: str = ""
    """intrusion, early_hand: the square the hand reaches toward; early_move: where the hand
    puts the piece."""
    delay_s: float = 0.0
    """intrusion, early_hand, early_move, camera_loss: sim seconds into the next trajectory."""
    duration_s: float = 0.0
    """camera_loss: how long no frame comes; intrusion: how long the hand dwells at the
    square (0: 0.3-1.2 s, drawn)."""


SafetyEventKind = Literal[
    "intrusion", "halt", "stopped", "resume", "camera_loss", "timeout", "slow", "full_speed"
]


@dataclass(frozen=True, kw_only=True)
class SafetyEvent:
    """One thing the workspace monitor saw or did (issue 23)."""

    kind: SafetyEventKind
    """intrusion: the first frame showing something in the workspace; camera_loss: frames
    stopped coming; halt: every arm's controlled stop begins; stopped: the arms stand;
    resume: clear for the clear time, the arms go on; timeout: the workspace stayed occupied
    too long (the motion is refused); slow: an intrusion farther from the moving arms' path
    than the protective separation slows them (speed and separation monitoring);
    full_speed: clear for the clear time after a slow-down, the arms back at full speed."""
    t_s: float
    """Sim time."""
    latency_s: float | None = None
    """halt, stopped: sim seconds since the intrusion's first frame."""
    least_distance_m: float | None = None
    """intrusion: least distance between the hand and any arm part while it lasted (sim
    ground truth; None off the sim or with no hand)."""
    speed_factor: float | None = None
    """slow: the lowest speed (clock rate, 1: as planned) the arms were slowed to."""
    separation_m: float | None = None
    """slow, halt: the separation the monitor measured between the intrusion and the moving
    arms' path ahead (horizontal, from the frame; None: a halt for another reason)."""


@dataclass(frozen=True, kw_only=True)
class SafetyQuery(Message):
    """Ask the sim for its safety figures since the last ask; optionally set the monitor."""

    KIND = "safety_query"
    monitor: Literal["keep", "on", "off"] = "keep"
    """Switch the workspace monitor on or off for the motions from now on."""
    human_hand: Literal["keep", "on", "off"] = "keep"
    """on: teleports are made by a person's hand the camera sees (from the side of the
    piece's colour; a captured piece from the capturer's), at human speed; off: teleports."""


@dataclass(frozen=True, kw_only=True)
class SafetyReport(Message):
    """The workspace monitor's events and the hand's ground truth since the last query."""

    KIND = "safety_report"
    stamp_s: float
    """Sim time."""
    monitor_on: bool
    """Whether the monitor watches the motions now."""
    events: tuple[SafetyEvent, ...]
    """In order."""
    hand_contacts: int
    """Physics steps in which MuJoCo listed a contact between the hand and an arm part."""
    least_distance_m: float | None
    """Least distance between the hand and any arm part (None: no hand came)."""
    monitor_frames: int
    """Monitor frames read."""
    reach_least_m: tuple[float, ...] = ()
    """Per finished hand reach, in order: its least distance to any arm part (m, capped at
    0.5; sim ground truth)."""
    clock: Literal["sim", "wall"] = "sim"
    """What the events' times count: sim seconds (the sim's own monitor), or wall seconds
    since the hardware gateway started (its monitor, which sees no sim time and no ground
    truth: no contacts, no distances)."""


# --- planner ---------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class PlanRequest(Message):
    """Plan the arm motion of one chess move in a position."""

    KIND = "plan_request"
    fen: str
    """Position before the move (as vision read it)."""
    move_uci: str
    """The move to carry out; the side to move's arm does it."""
    discard_slot: int
    """Index of the moving arm's next free tray slot."""
    reserve_piece: str | None = None
    """Promotion: the reserve piece to fetch (`whitequeen2`)."""
    repositions: tuple[Reposition, ...] = ()
    """Pieces to put back on their square's centre, after the move's actions. With
    `move_uci` empty the plan is only these (a repair: re-centre, re-place a dropped piece)."""
    arm: ArmId | None = None
    """Repositions only (empty move_uci): the arm that does them (None: the side to move's)."""
    stamp_s: float = 0.0
    """Robot time of the position planned in (places the planner's log on the sim timeline)."""
    part: PlanPart = "whole"
    """A capture may be planned in two parts, so the camera can see its victim gone before
    the capturing piece is put down on its square: `victim` carries only the victim to the
    tray, `rest` the rest of the move in the position with the victim already in the tray."""
    victim_xy_m: tuple[float, ...] | None = None
    """`victim` part: where to pick the victim when it is not at its square's centre (x, y:
    where vision saw it, or where the arm seeks a victim the magnet missed)."""


@dataclass(frozen=True, kw_only=True)
class Reposition:
    """Pick a piece where vision measured it and put it down on a square's centre."""

    square: str
    """Square it belongs on: in `fen` (the position as it should be) this square holds it."""
    x_m: float
    """Measured base centre x, board frame."""
    y_m: float
    """Measured base centre y, board frame."""


@dataclass(frozen=True, kw_only=True)
class PickPlaceAction:
    """Carry one piece from one space to another."""

    piece: PieceType
    """Type of the carried piece."""
    color: Color
    """Colour of the carried piece."""
    pick_space: str
    """Square, `tray:<arm>:<slot>` or `reserve:<piece name>`."""
    place_space: str
    """Square, `tray:<arm>:<slot>` or `reserve:<piece name>`."""
    grip_height_m: float
    """Tip height when touching the piece's top."""
    carry_height_m: float
    """Tip height while carrying over the other pieces (the planner may carry lower where its
    clearance check on every sample allows, never higher)."""
    pick_xy_m: tuple[float, ...] | None = None
    """Where to pick when the piece is not at pick_space's centre (x, y measured by vision);
    pick_space then names the space it belongs to."""


@dataclass(frozen=True, kw_only=True)
class PlanReply(Message):
    """The actions and the one trajectory that carries them out, ending at rest."""

    KIND = "plan_reply"
    actions: tuple[PickPlaceAction, ...]
    """Pick/place actions in execution order."""
    trajectory: ArmTrajectory
    """The whole motion, rest to rest."""
    plan_ms: float = 0.0
    """Wall time spent planning."""


@dataclass(frozen=True, kw_only=True)
class StraightMoveRequest(Message):
    """Time a straight rest-to-rest move of one arm's tip (a robot's own point move, UDP `a`)
    with the planner's point-move limits; the reply is the ArmTrajectory to run."""

    KIND = "straight_move_request"
    arm: ArmId
    """Which arm."""
    start_x_m: float
    """Tip x now, board frame."""
    start_y_m: float
    """Tip y now, board frame."""
    start_z_m: float
    """Tip z now, board frame."""
    end_x_m: float
    """Target x, board frame."""
    end_y_m: float
    """Target y, board frame."""
    end_z_m: float
    """Target z, board frame."""


# --- vision ----------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class CameraIntrinsics(Message):
    """All vision is told about a cell: what a person measures on their own rig (the camera's
    resolution and field of view, or its calibration matrix, and the board's square size). Not
    colours, piece shapes or heights, the camera's pose or the light: vision learns those from
    the images."""

    KIND = "camera_intrinsics"
    width_px: int
    """Image columns."""
    height_px: int
    """Image rows."""
    square_m: float
    """Side of one board square."""
    fovy_deg: float | None = None
    """Vertical field of view (square pixels, principal point at the image centre); or give
    fx_px..cy_px instead."""
    fx_px: float | None = None
    """Calibration matrix: focal length along x, pixels."""
    fy_px: float | None = None
    """Focal length along y, pixels."""
    cx_px: float | None = None
    """Principal point column (pixel (i, j) covers [i, i+1) x [j, j+1))."""
    cy_px: float | None = None
    """Principal point row."""


@dataclass(frozen=True, kw_only=True)
class DetectMoveRequest(Message):
    """Which legal move explains the change between two images."""

    KIND = "detect_move_request"
    fen_before: str
    """Position shown by image_before."""
    image_before: Image
    """Frame before the ply."""
    image_after: Image
    """Frame after the ply."""


@dataclass(frozen=True, kw_only=True)
class DetectMoveReply(Message):
    """The best explanation, or a desync naming the squares that disagree."""

    KIND = "detect_move_reply"
    move_uci: str | None
    """The detected move; None on desync."""
    confidence: float
    """0..1 for the chosen move."""
    runner_up_uci: str | None = None
    """Second-best legal move."""
    runner_up_confidence: float = 0.0
    """Its confidence."""
    desync_squares: tuple[str, ...] = ()
    """Squares whose reading no legal move explains."""
    reason: str = ""
    """Why it is a desync."""
    vision_ms: float = 0.0
    """Wall time spent."""
    off_centre_mm: dict[str, float] = field(default_factory=dict)
    """Detected move only: square -> how far its piece stands from the square's centre, for
    the squares of the after-position beyond the vision's report threshold."""
    off_centre_xy_m: dict[str, tuple[float, ...]] = field(default_factory=dict)
    """Same squares -> (dx, dy) of the piece's base centre from the square's centre."""


@dataclass(frozen=True, kw_only=True)
class ReadBoardRequest(Message):
    """Read a whole position from one image."""

    KIND = "read_board_request"
    image: Image
    """The frame."""
    expected_fen: str | None = None
    """When given, the reply says which squares differ from it."""
    off_centre_squares: tuple[str, ...] | None = None
    """The squares whose pieces' offsets the reply measures (None: every piece's). A check
    that asks about one square (a capture's victim gone) skips measuring the others, which
    costs most of a read."""


@dataclass(frozen=True, kw_only=True)
class ReadBoardReply(Message):
    """The piece placement seen in an image."""

    KIND = "read_board_reply"
    placement: str
    """FEN placement field."""
    mismatched_squares: tuple[str, ...] = ()
    """Squares that differ from expected_fen."""
    matches_expected: bool | None = None
    """None when no expected_fen was given."""
    vision_ms: float = 0.0
    """Wall time spent."""
    off_centre_mm: dict[str, float] = field(default_factory=dict)
    """Square -> how far its piece stands from the square's centre, for occupied squares
    beyond the vision's report threshold."""
    off_centre_xy_m: dict[str, tuple[float, ...]] = field(default_factory=dict)
    """Same squares -> (dx, dy) of the piece's base centre from the square's centre."""


@dataclass(frozen=True, kw_only=True)
class CalibrateReply(Message):
    """Board calibration from an image: the grid corners found and how well they fit."""

    KIND = "calibrate_reply"
    ok: bool
    """True when a board was found and the homography is sane."""
    corners_px: tuple[float, ...] = field(default_factory=tuple)
    """Outer board corners a8, h8, h1, a1 as x0,y0,x1,y1,... in image pixels."""
    reprojection_error_px: float = 0.0
    """RMS error of the grid fit."""
    detail: str = ""
    """Why calibration failed."""


# --- conductor's game directory --------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class PlyTiming:
    """Where a ply's wall time went."""

    vision_ms: float
    """Move detection."""
    solver_ms: float
    """Engine search."""
    plan_ms: float
    """Planning."""
    motion_s: float
    """Robot (sim or hardware) time of the arm motion."""
    wall_s: float
    """The whole ply."""
    execute_wall_s: float = 0.0
    """Wall time of the execution."""
    plan_compute_ms: float = 0.0
    """The planner's own compute inside plan_ms (the rest is the bus round trip)."""
    image_ms: float = 0.0
    """Fetching the before and after images."""
    truth_ms: float = 0.0
    """Reading the sim's ground truth for placement errors (0 behind a hardware robot)."""
    persist_ms: float = 0.0
    """The write-ahead of state.json inside the ply."""
    solver_wait_ms: float = 0.0
    """The part of solver_ms this ply waited for: all of it, unless the engine searched
    ahead, during the previous ply."""
    ahead_ms: float = 0.0
    """Engine search and planning for this ply done before it began, overlapped with the
    previous ply's execution and verification (0: none was)."""
    victim_check_ms: float = 0.0
    """A robot capture's check between its two plans that the victim left its square (the
    image and the board read; any seeking's motion is in motion_s and execute_wall_s)."""


@dataclass(frozen=True, kw_only=True)
class PlySafety:
    """A ply's safety row in report.json (the SafetyReport the sim gave after the ply)."""

    monitor_on: bool
    """Whether the workspace monitor watched the ply's motions."""
    events: tuple[SafetyEvent, ...]
    """intrusion, halt, stopped, resume, camera_loss, timeout, slow, full_speed, each with its
    time (`clock`)."""
    hand_contacts: int | None
    """Physics steps with a hand-arm contact (MuJoCo's contact list; None behind a hardware
    gateway, which has no ground truth)."""
    least_distance_m: float | None
    """Least hand-arm distance (None: no hand came, or no ground truth)."""
    reach_least_m: tuple[float, ...] = ()
    """Each hand reach's least distance to the arms (capped at 0.5 m)."""
    monitor_frames: int = 0
    """Monitor frames read during the ply."""
    clock: Literal["sim", "wall"] = "sim"
    """The events' times: sim seconds, or wall seconds since the hardware gateway started."""


@dataclass(frozen=True, kw_only=True)
class PlyRecord:
    """One report.json ply row (schema in docs/ARCHITECTURE.md)."""

    ply: int
    """1-based ply number."""
    color: Color
    """Who moved."""
    actor: Actor
    """What moved for that side."""
    move_uci: str
    """The move executed (engine, PGN or typed)."""
    san: str
    """The same in SAN."""
    detected_uci: str | None
    """What vision's move detection read from the images alone; None when it read no move, or
    when no detection ran (a ply completed on --resume)."""
    detection_ok: bool | None
    """Vision's move detection read the executed move; None when no detection ran."""
    detection_confidence: float | None
    """Vision's confidence in its reading; None when no detection ran."""
    fen_after: str
    """Position after the ply."""
    timing: PlyTiming
    """Where the time went."""
    placement_error_mm: dict[str, float]
    """Moved piece -> ground-truth distance from its target (sim only)."""
    faults: tuple[str, ...]
    """What went wrong and how it was repaired."""
    confirmed_by: Literal["detection", "board_read"] = "detection"
    """How the ply was confirmed: vision's move detection, or a full-board read (--resume, or
    a detection that did not read the executed move)."""
    clock_s: float | None = None
    """The mover's clock after the move, increment added (None: no time control)."""
    clock_used_s: float | None = None
    """What the ply took off the mover's clock (docs/ARCHITECTURE.md, *Clocks*)."""
    safety: PlySafety | None = None
    """The workspace monitor's events and the hand's ground truth during the ply (sim only;
    None: not asked, e.g. behind a hardware robot)."""


@dataclass(frozen=True, kw_only=True)
class GameOptions:
    """The options a game was started with (a resumed game keeps them)."""

    white: Actor = "robot"
    """Who plays white."""
    black: Actor = "robot"
    """Who plays black."""
    movetime: float = 0.1
    """Engine seconds per move."""
    skill_white: int | None = None
    """White's skill level (None: full strength)."""
    skill_black: int | None = None
    """Black's skill level."""
    seed: int = 0
    """Seed of the skill draws."""
    max_plies: int | None = None
    """Stop after this many plies."""
    pgn_moves: tuple[str, ...] | None = None
    """UCI moves the robots play instead of asking the engine (--pgn-in)."""
    pgn_result: str = "*"
    """Result of the --pgn-in game, given when its moves run out."""
    pgn_termination: str = ""
    """Termination tag of the --pgn-in game."""
    date: str = "????.??.??"
    """PGN date the game started."""
    site: str = ""
    """PGN Site: the sim, or the robot's URL."""
    engine_white: str = ""
    """Name of the engine that played white (filled on its first move)."""
    engine_black: str = ""
    """Name of the engine that played black."""
    skill_emulated_white: bool = False
    """White's skill was emulated by the solver (Stockfish's rule, drawn by the solver)."""
    skill_emulated_black: bool = False
    """Black's skill was emulated by the solver."""
    draw_claims: bool = True
    """Robots claim threefold repetition and fifty-move draws (False: --no-draw-claims)."""
    time_control_white: str | None = None
    """White's clock as `BASE+INC` seconds (None: no clock)."""
    time_control_black: str | None = None
    """Black's clock."""
    game_id: str = ""
    """The game's id on the bus (GameView.game_id): a resumed game keeps it."""
    cell: str = "paper"
    """Name of the cell file the game was played in (report.json `cell.name`, PGN `Cell`);
    absent from files written before cell files: the paper cell."""
    cell_file: str = ""
    """Its absolute path ("": the built-in paper cell)."""


@dataclass(frozen=True, kw_only=True)
class GameRecordFile(Message):
    """state.json: everything --resume needs to continue a game."""

    KIND = "game_record"
    state_version: int
    """Layout version of this file (the conductor refuses any other)."""
    start_fen: str
    """Position the game started from."""
    moves_uci: tuple[str, ...]
    """Confirmed moves."""
    pieces: dict[str, str]
    """Square -> physical piece name."""
    tray_used: dict[str, int]
    """Arm -> filled discard slots."""
    reserve_used: tuple[str, ...]
    """Promotion pieces taken from the reserve."""
    plies: tuple[PlyRecord, ...]
    """report.json rows, one per confirmed ply."""
    pending_uci: str | None
    """A move being executed when the file was written (write-ahead for resume)."""
    options: GameOptions
    """How the game was started."""
    result: str
    """PGN result so far."""
    termination: str | None
    """Why the game ended (report.json's token), None while it runs."""
    termination_text: str = ""
    """The same for a reader (the comment on the PGN result)."""
    faults: tuple[str, ...] = ()
    """Faults outside any ply (resume, resync)."""
    clocks_s: dict[str, float] = field(default_factory=dict)
    """Colour -> what its clock holds between plies (the sides with a time control)."""


# --- gateway ---------------------------------------------------------------------------------


Dialect = Literal["tagged", "paper"]
"""The UDP robot protocol's dialects (docs/PROTOCOL.md): `tagged` (the default) is Table 3 +
`<seq>#` tags + timed plans + halt + the `reserve` space; `paper` is Table 3 only."""
DIALECTS: tuple[Dialect, ...] = get_args(Dialect)
"""Every dialect, the default first."""


@dataclass(frozen=True, kw_only=True)
class GatewayStats(Message):
    """Counters of a UDP gateway since it started (inbound: what it executed; hardware: what
    it sent). Tests compare `commands_executed` with the distinct commands a controller sent."""

    KIND = "gateway_stats"
    role: Literal["inbound", "hardware"]
    """Which gateway answers."""
    datagrams_received: int = 0
    """UDP datagrams received (requests inbound, replies on hardware)."""
    commands_executed: int = 0
    """Inbound: commands handed to the robot's bus routes (each tagged seq at most once)."""
    executed_by_command: dict[str, int] = field(default_factory=dict)
    """Inbound: commands_executed split by command letter (r, i, p, a, m)."""
    errors_sent: int = 0
    """Inbound: `err` replies sent (bad datagrams and refused commands)."""
    duplicates_ignored: int = 0
    """Inbound: copies of a command still executing, dropped."""
    replies_replayed: int = 0
    """Inbound: stored replies sent again for an already executed seq."""
    commands_sent: int = 0
    """Hardware: distinct tagged commands sent."""
    datagrams_sent: int = 0
    """Hardware: datagrams sent, resends included."""
    resends: int = 0
    """Hardware: resends after a silence."""
    stray_replies: int = 0
    """Hardware: replies dropped (another seq, unparsable)."""
    timeouts: int = 0
    """Hardware: commands that got no reply before their deadline."""
    dialect: Dialect = "tagged"
    """Which dialect the link speaks (docs/PROTOCOL.md)."""
    controller_restarts: int = 0
    """Inbound: controllers recognised as restarted (their tags counted from the start)."""
    probes: int = 0
    """Hardware, paper dialect: `r` probes sent to flush the copies of a resent command."""


# --- a match (services.match): match.json -------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ServiceRestart:
    """One restart by a supervisor (a line of its restarts.jsonl)."""

    service: str
    """The supervised service's name (`sim`, `vision-r1`, ...)."""
    exit: int
    """Its exit status (negative: killed by that signal)."""
    backoff_s: float
    """Wall seconds the supervisor waited before starting it again."""
    wall_time_s: float
    """When it was started again (Unix time)."""


@dataclass(frozen=True, kw_only=True)
class BoardSummary:
    """One board's game in match.json, from its game directory's report.json and game.pgn."""

    board: int
    """1-based board number (the PGN `Board` tag)."""
    cell: str
    """Its cell id on the bus."""
    game_dir: str
    """Its game directory, relative to the match directory."""
    seed: int
    """Its seed: the match seed + board - 1."""
    white: str
    """PGN White."""
    black: str
    """PGN Black."""
    result: str
    """PGN result (`*`: unfinished, e.g. --max-plies)."""
    termination: str | None
    """report.json's termination token; None when the game did not end."""
    termination_text: str
    """The PGN Termination."""
    plies: int
    """Plies played."""
    plies_read_right: int
    """Plies whose move vision read from the images alone equal to the move executed."""
    plies_misread: tuple[int, ...]
    """Ply numbers where vision's reading differed from the executed move."""
    plies_board_read: int
    """Plies no move detection ran for, confirmed by a full-board read (completed on
    --resume)."""
    motion_s: float
    """Sum of the plies' arm motion (sim seconds)."""
    ply_wall_s: float
    """Sum of the plies' wall seconds."""
    wall_s: float
    """Wall seconds from the board's first conductor start to its last exit."""
    max_placement_error_mm: float
    """Largest ground-truth distance of a moved piece from its target."""
    conductor_exit: int
    """The last conductor's exit status (0: the game ran to its end)."""
    conductor_resumes: int
    """Times the conductor died by a signal and was resumed from the game directory."""
    service_restarts: tuple[ServiceRestart, ...]
    """Restarts of the board's own services (its sim, its recording sink)."""
    plies_unread: int = 0
    """Plies whose images vision's move detection could not explain (it read no move); a
    full-board read confirmed them."""


@dataclass(frozen=True, kw_only=True)
class CrosstableRow:
    """One player's line of the crosstable."""

    player: str
    """PGN name; `(as white)` / `(as black)` added when both sides of a game share a name."""
    games: int
    """Games played, unfinished ones included."""
    score: float
    """Points from finished games: 1 a win, 0.5 a draw."""
    wins: int
    draws: int
    losses: int
    unfinished: int
    """Games with result `*`."""
    against: dict[str, str]
    """Opponent -> this player's results against them, board order (`1`, `=`, `0`, `*`)."""


@dataclass(frozen=True, kw_only=True)
class ReplicaRequests:
    """How many requests one replica of the pool answered."""

    replica: str
    """The supervised process's name (`vision-r1`, `planner-r2`, ...)."""
    requests: int
    """Requests it answered, across its restarts."""
    by_cell: dict[str, int]
    """The same, per board cell that asked."""


@dataclass(frozen=True, kw_only=True)
class MatchSummary(Message):
    """match.json: a match's games, figures per board, crosstable and restarts."""

    KIND = "match_summary"
    boards: int
    """Boards played at once."""
    replicas: int
    """Replicas of vision, planner and solver shared by every board."""
    seed: int
    """The match seed (board i used seed + i - 1)."""
    wall_s: float
    """Wall seconds from the first service's start to the last board's end."""
    plies: int
    """Plies of every board."""
    plies_per_wall_s: float
    """plies / wall_s: the match's throughput."""
    complete: bool
    """Every board's game ran to its end (its conductor exited 0)."""
    games: tuple[BoardSummary, ...]
    """One per board, board order."""
    crosstable: tuple[CrosstableRow, ...]
    """Players by score, best first."""
    pool_restarts: tuple[ServiceRestart, ...]
    """Restarts of the shared processes (router, vision, planner and solver replicas)."""
    replica_requests: tuple[ReplicaRequests, ...] = ()
    """Each replica's answered requests, by name (empty in a match.json from before them)."""


ALL_MESSAGES: tuple[type[Message], ...] = (
    ErrorReply,
    Progress,
    OkReply,
    Empty,
    BestMoveRequest,
    BestMoveReply,
    GameState,
    ReadyReply,
    Image,
    TeleportCommand,
    ResetCommand,
    ArmTrajectory,
    TrajectoryDone,
    MoveToPointCommand,
    MagnetCommand,
    ArmState,
    PiecePoses,
    FaultCommand,
    PlanRequest,
    PlanReply,
    DetectMoveRequest,
    DetectMoveReply,
    ReadBoardRequest,
    ReadBoardReply,
    CalibrateReply,
    CameraIntrinsics,
    GatewayStats,
    GameRecordFile,
    MatchSummary,
    StraightMoveRequest,
    GameView,
    HumanAction,
    SafetyQuery,
    SafetyReport,
    HaltCommand,
)
"""Every message type, for JSON Schema export."""
