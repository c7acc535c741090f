"""The game directory: game.pgn, state.json (resume), report.json — each written atomically."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from schemas.codec import MessageError
from schemas.messages import PlyRecord
from services.common import jsonl
from services.conductor.game import Game, GameRecord, RowTexts, pgn_termination, with_plies
from services.conductor.safety import summary as safety_summary

STATE_FILE = "state.json"
PGN_FILE = "game.pgn"
REPORT_FILE = "report.json"
REPORT_SCHEMA_VERSION = 1


def write_atomic(path: Path, text: str) -> None:
    """Write via a temp file + rename in the same folder, so a crash never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_restarts(path: Path | None) -> list[dict[str, Any]] | None:
    """The supervisor's restart log (one JSON object a line), None when there is none. A line
    that is not a JSON object (one being written as we read) is left for the next read."""
    if path is None or not path.is_file():
        return None
    return jsonl.objects(path.read_text(errors="replace"))


RECENTRED_MARK = "off centre; re-centred"
"""In a ply's fault line, what the re-centring repair writes (repair.BoardCheck._recentre)."""
ROW_KEYS = (
    "ply",
    "color",
    "actor",
    "move_uci",
    "san",
    "detected_uci",
    "detection_ok",
    "detection_confidence",
    "confirmed_by",
    "fen_after",
    "timing",
    "placement_error_mm",
    "faults",
    "clock_s",
    "clock_used_s",
)
"""A report.json row's keys in their order (docs/ARCHITECTURE.md); `safety` follows when the
ply has one."""
TIMING_KEYS = (
    "vision_ms",
    "solver_ms",
    "solver_wait_ms",
    "ahead_ms",
    "plan_ms",
    "plan_compute_ms",
    "motion_s",
    "execute_wall_s",
    "victim_check_ms",
    "image_ms",
    "truth_ms",
    "persist_ms",
    "wall_s",
)
"""A row's `timing` keys in their order."""


def recentrings(plies: Sequence[PlyRecord]) -> int:
    """Pieces the re-centring repair put back on their square's centre in these plies."""
    return sum(1 for p in plies for f in p.faults if RECENTRED_MARK in f)


def report_row(ply: PlyRecord) -> dict[str, Any]:
    """A ply's report.json row: the PlyRecord's fields in the report's order, `safety` only
    when the ply has one."""
    raw = asdict(ply)
    row = {key: raw[key] for key in ROW_KEYS}
    row["timing"] = {key: raw["timing"][key] for key in TIMING_KEYS}
    if ply.safety is not None:
        row["safety"] = raw["safety"]
    return row


def report(
    game: Game,
    restarts: list[dict[str, Any]] | None = None,
    rows: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """report.json per docs/ARCHITECTURE.md; `service_restarts` only when there is a log;
    `rows`: what goes under `plies` (None: each ply's report_row)."""
    rec = game.record
    opts = rec.options
    controls = {"white": opts.time_control_white, "black": opts.time_control_black}
    if rows is None:
        rows = [report_row(p) for p in rec.plies]
    out: dict[str, Any] = {
        "schema_version": REPORT_SCHEMA_VERSION,
        "result": rec.result,
        "termination": rec.termination,
        "termination_text": rec.termination_text,
        "pgn_termination": pgn_termination(rec.termination, rec.result, opts.pgn_termination),
        "draw_claims": opts.draw_claims,
        "time_control": controls if any(controls.values()) else None,
        "clocks_s": dict(rec.clocks_s) if rec.clocks_s else None,
        "start_fen": rec.start_fen,
        "final_fen": game.fen,
        "faults": rec.faults,
        "recentrings": recentrings(rec.plies),
        "cell": {"name": opts.cell or "paper", "path": opts.cell_file or None},
    }
    if restarts is not None:
        out["service_restarts"] = restarts
    figures = safety_summary(
        [{"safety": asdict(p.safety)} for p in rec.plies if p.safety is not None]
    )
    if figures is not None:
        out["safety"] = figures
    out["plies"] = rows
    return out


class ReportTexts:
    """report.json's text for a game, each ply row's text kept while the row is unchanged, so
    a save after each ply does not cost more as the game grows."""

    def __init__(self) -> None:
        self._rows = RowTexts()

    def text(self, game: Game, restarts: list[dict[str, Any]] | None = None) -> str:
        """report.json's text (`report` indented)."""
        plies = game.record.plies
        missing = self._rows.missing(plies)
        new = {i: json.dumps(report_row(plies[i]), indent=1) for i in missing}
        return with_plies(report(game, restarts, rows=[]), self._rows.texts(plies, new))


def report_text(game: Game, restarts: list[dict[str, Any]] | None = None) -> str:
    """report.json's text, made afresh (a saving session keeps a ReportTexts)."""
    return ReportTexts().text(game, restarts)


def save(
    out_dir: Path,
    game: Game,
    headers: dict[str, str],
    restarts_log: Path | None = None,
    texts: ReportTexts | None = None,
) -> None:
    """Persist everything after a ply (state first: it is what resume trusts); the report
    takes the supervisor's restarts from `restarts_log` as they stand now."""
    save_state(out_dir, game)
    write_atomic(out_dir / PGN_FILE, game.pgn(headers))
    report = (texts or ReportTexts()).text(game, read_restarts(restarts_log))
    write_atomic(out_dir / REPORT_FILE, report)


def save_state(out_dir: Path, game: Game) -> None:
    """Persist only what resume trusts (the write-ahead inside a ply: the PGN and report
    change only when the ply is done, and are written then)."""
    write_atomic(out_dir / STATE_FILE, game.record.to_json())


def load(out_dir: Path) -> Game:
    """The game persisted in a directory; ValueError, one line naming what is missing or the
    field that is wrong."""
    if not out_dir.is_dir():
        raise ValueError(f"{out_dir} is not a directory")
    path = out_dir / STATE_FILE
    if not path.is_file():
        raise ValueError(f"no {STATE_FILE} in {out_dir}: nothing to resume")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    if not text.strip():
        raise ValueError(f"{path} is empty: not a game state")
    try:
        return Game(GameRecord.from_json(text))
    except MessageError as exc:
        raise ValueError(f"{path} is not a valid game state: {exc}") from None
