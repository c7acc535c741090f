"""The game directory: game.pgn, state.json (resume), report.json — each written atomically."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from schemas.codec import MessageError
from services.common import jsonl
from services.conductor.game import Game, GameRecord, pgn_termination, with_plies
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
"""In a ply's fault line, what the loop's re-centring repair writes (loop._recentre)."""


def recentrings(plies: list[dict[str, Any]]) -> int:
    """Pieces the re-centring repair put back on their square's centre in these plies."""
    return sum(1 for p in plies for f in p.get("faults", ()) if RECENTRED_MARK in f)


def report(game: Game, restarts: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """report.json per docs/ARCHITECTURE.md; `service_restarts` only when there is a log."""
    rec = game.record
    opts = rec.options
    controls = {c: opts.get(f"time_control_{c}") for c in ("white", "black")}
    out: dict[str, Any] = {
        "schema_version": REPORT_SCHEMA_VERSION, "result": rec.result,
        "termination": rec.termination, "termination_text": rec.termination_text,
        "pgn_termination": pgn_termination(rec.termination, rec.result,
                                           str(opts.get("pgn_termination") or "")),
        "draw_claims": bool(opts.get("draw_claims", True)),
        "time_control": controls if any(controls.values()) else None,
        "clocks_s": dict(rec.clocks_s) if rec.clocks_s else None,
        "start_fen": rec.start_fen, "final_fen": game.fen, "faults": rec.faults,
        "recentrings": recentrings(rec.plies),
        "cell": {"name": opts.get("cell") or "paper", "path": opts.get("cell_file") or None}}
    if restarts is not None:
        out["service_restarts"] = restarts
    figures = safety_summary(rec.plies)
    if figures is not None:
        out["safety"] = figures
    out["plies"] = rec.plies
    return out


def save(out_dir: Path, game: Game, headers: dict[str, str],
         restarts_log: Path | None = None) -> None:
    """Persist everything after a ply (state first: it is what resume trusts); the report
    takes the supervisor's restarts from `restarts_log` as they stand now."""
    save_state(out_dir, game)
    write_atomic(out_dir / PGN_FILE, game.pgn(headers))
    write_atomic(out_dir / REPORT_FILE, report_text(game, read_restarts(restarts_log)))


def report_text(game: Game, restarts: list[dict[str, Any]] | None = None) -> str:
    """report.json's text (`report` indented); each ply row's text is kept while the row is
    unchanged, so a save after each ply does not cost more as the game grows."""
    head = report(game, restarts)
    cache: dict[str, str] = game.record.__dict__.setdefault("_report_json", {})
    if len(cache) > 2 * len(game.record.plies) + 16:
        cache.clear()
    rows = []
    for row in head.pop("plies"):
        key = json.dumps(row)
        text = cache.get(key)
        if text is None:
            text = cache[key] = json.dumps(row, indent=1)
        rows.append(text)
    return with_plies({**head, "plies": []}, rows)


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
