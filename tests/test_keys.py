"""The key grammar: every route builds and parses back; malformed keys are refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas import keys
from schemas.keys import KeyGrammarError, Routes


@pytest.mark.parametrize("route", list(Routes), ids=lambda r: r.name)
def test_every_route_round_trips(route: Routes) -> None:
    pattern = route.value.pattern
    arm = "b" if "{arm}" in pattern else None
    service = "vision" if "{service}" in pattern else None
    replica = "r2" if "{replica}" in pattern else None
    cell = keys.POOL_CELL if route is Routes.REPLICA_ALIVE else "cell-7"
    key = keys.build(route, cell, arm=arm, service=service, replica=replica)
    assert key.startswith(f"chessbot/@v1/{cell}/")
    parsed = keys.parse(key)
    assert (parsed.cell, parsed.route, parsed.arm, parsed.service, parsed.replica) == (
        cell,
        route,
        arm,
        service,
        replica,
    )


@pytest.mark.parametrize("route", [r for r in Routes if r.value.pool], ids=lambda r: r.name)
def test_pooled_routes_address_one_replica_in_a_verbatim_chunk(route: Routes) -> None:
    key = keys.build(route, "board2", replica="1")
    assert key == f"chessbot/@v1/board2/{route.value.pattern}/@1"
    assert keys.parse(key) == keys.ParsedKey("board2", route, replica="1")
    assert keys.build(route, keys.ANY_CELL).startswith("chessbot/@v1/*/")


def test_replicas_and_the_pool_cell_are_checked() -> None:
    with pytest.raises(KeyGrammarError, match="not pooled"):
        keys.build(Routes.ROBOT_READY, replica="1")
    with pytest.raises(KeyGrammarError, match="replica id 'R!'"):
        keys.build(Routes.PLANNER_PLAN, replica="R!")
    with pytest.raises(KeyGrammarError, match="reserved"):
        keys.check_cell(keys.POOL_CELL)
    with pytest.raises(KeyGrammarError, match="cell id"):
        keys.build(Routes.ROBOT_READY, keys.ANY_CELL)
    with pytest.raises(KeyGrammarError, match="takes no replica"):
        keys.parse("chessbot/@v1/cell0/robot/ready/@1")


def test_wildcards_replace_placeholders() -> None:
    assert keys.wildcard(Routes.ARM_STATE) == "chessbot/@v1/cell0/robot/arm/*/state"
    assert keys.wildcard(Routes.ALIVE, "c1") == "chessbot/@v1/c1/alive/*"


@pytest.mark.parametrize(
    ("key", "fragment"),
    [
        ("other/@v1/cell0/robot/ready", "does not start with"),
        ("chessbot/@v2/cell0/robot/ready", "version '@v2'"),
        ("chessbot/@v1/Cell!/robot/ready", "cell id"),
        ("chessbot/@v1/cell0/robot/arm/x/state", "arm 'x'"),
        ("chessbot/@v1/cell0/robot/fly", "no route 'robot/fly'"),
        ("chessbot/@v1/cell0", "does not start with"),
    ],
)
def test_malformed_keys_are_refused(key: str, fragment: str) -> None:
    with pytest.raises(KeyGrammarError) as info:
        keys.parse(key)
    assert fragment in str(info.value)


def test_build_checks_its_parts() -> None:
    with pytest.raises(KeyGrammarError, match="arm 'q'"):
        keys.build(Routes.ARM_MAGNET, arm="q")
    with pytest.raises(KeyGrammarError, match="takes no arm"):
        keys.build(Routes.ROBOT_READY, arm="w")
    with pytest.raises(KeyGrammarError, match="cell id"):
        keys.build(Routes.ROBOT_READY, "a/b")
    with pytest.raises(KeyGrammarError, match="service name"):
        keys.build(Routes.ALIVE, service="Bad Name")


def test_the_architecture_page_names_every_route() -> None:
    """docs/ARCHITECTURE.md's route table is what a newcomer reads: no route missing from it."""
    page = (Path(__file__).parent.parent / "docs" / "ARCHITECTURE.md").read_text()
    missing = [
        route.name
        for route in Routes
        if "`" + route.value.pattern.replace("{", "<").replace("}", ">") + "`" not in page
    ]
    assert not missing, missing
