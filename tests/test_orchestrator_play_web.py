"""`chessbot run --play-web [PORT]` laid out without starting anything: the page's server
among the game's processes, the conductor told to take the human's moves from the bus, the
token only in the environment, and what the option does not go with."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.match.options import TOKEN_ENV, RunError, parse
from services.match.plan import conductor_argv, supervised


def _argvs(argv: list[str], caller: Path) -> tuple[dict[str, tuple[str, ...]], dict[str, str]]:
    req = parse(argv, caller)
    out = {
        s.name: s.argv
        for specs in supervised(req.plan, "py", req.options, [7001]).values()
        for s in specs
    }
    out["conductor"] = tuple(
        conductor_argv(
            req.plan, req.plan.boards[0], "py", resume=False, cell_file=req.options.cell_file
        )
    )
    return out, req.env


def test_the_page_is_started_with_the_game_and_its_token_stays_off_command_lines(
    tmp_path: Path,
) -> None:
    argvs, env = _argvs(["--white", "human", "--play-web", "--out", "g"], tmp_path)
    webplay = argvs["webplay"]
    assert webplay[:3] == ("py", "-m", "services.webplay")
    assert webplay[webplay.index("--port") + 1] == "8080" and "--rerun-url" not in webplay
    conductor = argvs["conductor"]
    assert conductor[conductor.index("--play-web") + 1] == "8080"
    token = env[TOKEN_ENV]
    assert len(token) >= 20 and not any(token in " ".join(a) for a in argvs.values())
    argvs, _ = _argvs(
        ["--black", "human", "--play-web", "8123", "--web", "9123", "--out", "g2"], tmp_path
    )
    webplay = argvs["webplay"]
    assert webplay[webplay.index("--port") + 1] == "8123"
    assert webplay[webplay.index("--rerun-url") + 1] == (
        "http://127.0.0.1:9123/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A7001%2Fproxy"
    )
    assert "webplay" not in _argvs(["--white", "human", "--out", "g3"], tmp_path)[0]


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["--white", "human", "--play-web", "--boards", "2"], "plays one game from a page"),
        (["--white", "human", "--play-web", "--serve"], "exclude each other"),
        (["--white", "human", "--play-web", "70000"], "the port must be in 1..65535"),
    ],
)
def test_what_play_web_does_not_go_with(argv: list[str], why: str, tmp_path: Path) -> None:
    with pytest.raises(RunError, match=why):
        parse(argv, tmp_path)
