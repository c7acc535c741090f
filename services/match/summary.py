"""A match's outputs from its boards' game directories, pure: match.pgn (every game, tagged
with its Round and Board), the crosstable, match.json's figures, and the table printed at the
end. Inputs are the texts and objects the runner read; nothing here touches a process.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import chess.pgn

from schemas.messages import (
    BoardSummary,
    CrosstableRow,
    MatchSummary,
    ReplicaRequests,
    ServiceRestart,
)

EVENT = "ChessBot match"
ROUND = "1"
"""Every board plays at once: one round, N boards."""
POINTS = {"1-0": (1.0, 0.0), "0-1": (0.0, 1.0), "1/2-1/2": (0.5, 0.5)}
MARK = {1.0: "1", 0.5: "=", 0.0: "0"}


@dataclass(frozen=True, kw_only=True)
class BoardOutcome:
    """What the runner knows of one board once its game is over."""

    board: int
    cell: str
    game_dir: str
    seed: int
    report: dict[str, Any] | None
    """report.json, None when the board never wrote one."""
    pgn: str | None
    """game.pgn's text."""
    restarts: list[dict[str, Any]]
    """The board supervisor's restarts.jsonl entries."""
    wall_s: float
    conductor_exit: int
    conductor_resumes: int


def restart_of(entry: dict[str, Any]) -> ServiceRestart:
    """A restarts.jsonl line as a typed entry (missing fields read as 0 / unknown)."""
    return ServiceRestart(
        service=str(entry.get("service", "?")),
        exit=int(entry.get("exit", 0)),
        backoff_s=float(entry.get("backoff_s", 0.0)),
        wall_time_s=float(entry.get("wall_time", 0.0)),
    )


def _game(pgn: str | None) -> chess.pgn.Game | None:
    return chess.pgn.read_game(io.StringIO(pgn)) if pgn else None


def board_summary(outcome: BoardOutcome) -> BoardSummary:
    """One board's figures from its report and PGN."""
    report = outcome.report or {}
    plies: list[dict[str, Any]] = list(report.get("plies", []))
    game = _game(outcome.pgn)
    headers = game.headers if game is not None else {}
    read_right = [p for p in plies if p.get("detected_uci") == p.get("move_uci")]
    misread = [
        int(p["ply"])
        for p in plies
        if p.get("detected_uci") is not None and p.get("detected_uci") != p.get("move_uci")
    ]
    errors = [float(e) for p in plies for e in p.get("placement_error_mm", {}).values()]
    return BoardSummary(
        board=outcome.board,
        cell=outcome.cell,
        game_dir=outcome.game_dir,
        seed=outcome.seed,
        white=headers.get("White", "?"),
        black=headers.get("Black", "?"),
        result=str(report.get("result", "*")),
        termination=report.get("termination"),
        termination_text=str(report.get("termination_text", "")),
        plies=len(plies),
        plies_read_right=len(read_right),
        plies_misread=tuple(misread),
        plies_board_read=sum(
            1 for p in plies if p.get("detected_uci") is None and p.get("detection_ok") is not False
        ),
        plies_unread=sum(
            1 for p in plies if p.get("detected_uci") is None and p.get("detection_ok") is False
        ),
        motion_s=round(sum(float(p["timing"]["motion_s"]) for p in plies), 3),
        ply_wall_s=round(sum(float(p["timing"]["wall_s"]) for p in plies), 3),
        wall_s=round(outcome.wall_s, 3),
        max_placement_error_mm=round(max(errors, default=0.0), 3),
        conductor_exit=outcome.conductor_exit,
        conductor_resumes=outcome.conductor_resumes,
        service_restarts=tuple(restart_of(e) for e in outcome.restarts),
    )


def players(game: BoardSummary) -> tuple[str, str]:
    """The crosstable names of a game's two sides: the PGN names, told apart by colour when
    they are the same (an engine playing itself)."""
    if game.white == game.black:
        return f"{game.white} (as white)", f"{game.black} (as black)"
    return game.white, game.black


def crosstable(games: Sequence[BoardSummary]) -> tuple[CrosstableRow, ...]:
    """Every player's score and results against each opponent, best score first."""
    rows: dict[str, dict[str, Any]] = {}

    def row(name: str) -> dict[str, Any]:
        return rows.setdefault(
            name,
            {
                "games": 0,
                "score": 0.0,
                "wins": 0,
                "draws": 0,
                "losses": 0,
                "unfinished": 0,
                "against": {},
            },
        )

    for game in games:
        white, black = players(game)
        for me, other, side in ((white, black, 0), (black, white, 1)):
            r = row(me)
            r["games"] += 1
            points = POINTS.get(game.result)
            if points is None:
                r["unfinished"] += 1
                mark = "*"
            else:
                mine = points[side]
                r["score"] += mine
                r["wins" if mine == 1.0 else "draws" if mine == 0.5 else "losses"] += 1
                mark = MARK[mine]
            r["against"][other] = (r["against"].get(other, "") + " " + mark).strip()
    ordered = sorted(rows.items(), key=lambda item: (-item[1]["score"], item[0]))
    return tuple(CrosstableRow(player=name, **r) for name, r in ordered)


def replica_requests(counts: dict[str, dict[str, Any]]) -> tuple[ReplicaRequests, ...]:
    """Each replica's count file (name -> its contents) as typed entries, name order; a
    malformed count reads as none."""
    out = []
    for name, raw in sorted(counts.items()):
        cells = raw.get("by_cell") if isinstance(raw, dict) else None
        by_cell = (
            {str(k): int(v) for k, v in cells.items() if isinstance(v, int)}
            if isinstance(cells, dict)
            else {}
        )
        out.append(ReplicaRequests(replica=name, requests=sum(by_cell.values()), by_cell=by_cell))
    return tuple(out)


def summarize(
    outcomes: Sequence[BoardOutcome],
    *,
    replicas: int,
    seed: int,
    wall_s: float,
    pool_restarts: Sequence[dict[str, Any]],
    requests: dict[str, dict[str, Any]] | None = None,
) -> MatchSummary:
    """match.json."""
    games = tuple(board_summary(o) for o in outcomes)
    plies = sum(g.plies for g in games)
    return MatchSummary(
        boards=len(games),
        replicas=replicas,
        seed=seed,
        wall_s=round(wall_s, 3),
        plies=plies,
        plies_per_wall_s=round(plies / wall_s, 4) if wall_s > 0 else 0.0,
        complete=all(g.conductor_exit == 0 for g in games),
        games=games,
        crosstable=crosstable(games),
        pool_restarts=tuple(restart_of(e) for e in pool_restarts),
        replica_requests=replica_requests(requests or {}),
    )


def match_pgn(outcomes: Sequence[BoardOutcome]) -> str:
    """Every board's game in one PGN file, board order, each tagged Event, Round and Board."""
    texts = []
    for outcome in outcomes:
        game = _game(outcome.pgn)
        if game is None:
            continue
        game.headers["Event"] = EVENT
        game.headers["Round"] = ROUND
        game.headers["Board"] = str(outcome.board)
        texts.append(
            game.accept(chess.pgn.StringExporter(headers=True, variations=True, comments=True))
        )
    return "\n\n".join(texts) + "\n" if texts else ""


def crosstable_text(summary: MatchSummary) -> str:
    """crosstable.txt: the players' table (score, W/D/L, results per opponent), then the
    pairings board by board."""
    rows = summary.crosstable
    width = max([len(r.player) for r in rows] + [6])
    lines = [
        f"{EVENT}: {summary.boards} boards, {summary.replicas} replicas, seed {summary.seed}",
        "",
    ]
    head = f"{'#':>2}  {'player':<{width}}  games  score   +   =   -   *"
    head += "".join(f"  {i + 1:^7}" for i in range(len(rows)))
    lines.append(head)
    for i, r in enumerate(rows):
        cells = "".join(
            f"  {'x' if o.player == r.player else r.against.get(o.player, ''):^7}" for o in rows
        )
        lines.append(
            f"{i + 1:>2}  {r.player:<{width}}  {r.games:>5}  {r.score:>5g}  "
            f"{r.wins:>2}  {r.draws:>2}  {r.losses:>2}  {r.unfinished:>2}{cells}"
        )
    lines += ["", "board  result   plies  white / black"]
    for g in summary.games:
        lines.append(f"{g.board:>5}  {g.result:<7}  {g.plies:>5}  {g.white} / {g.black}")
    return "\n".join(lines) + "\n"


def summary_table(summary: MatchSummary) -> str:
    """The table printed when the match ends: one row per board, then the totals."""
    lines = ["board   result   plies  read right  motion s  wall s  restarts  termination"]
    for g in summary.games:
        restarts = g.conductor_resumes + len(g.service_restarts)
        lines.append(
            f"board{g.board:<3} {g.result:<7}  {g.plies:>5}  "
            f"{g.plies_read_right:>4}/{g.plies:<5}  {g.motion_s:>8.1f}  "
            f"{g.wall_s:>6.1f}  {restarts:>8}  {g.termination_text or '(did not end)'}"
        )
    lines.append(
        f"match: {summary.plies} plies in {summary.wall_s:.1f} s wall = "
        f"{summary.plies_per_wall_s:.2f} plies/s; pool restarts "
        f"{len(summary.pool_restarts)}; "
        f"{'every game ran to its end' if summary.complete else 'NOT every game ended'}"
    )
    return "\n".join(lines) + "\n"
