"""The key grammar: every route builds and parses back; malformed keys are refused."""

from __future__ import annotations

import pytest

from schemas import keys
from schemas.keys import KeyGrammarError, Routes


@pytest.mark.parametrize("route", list(Routes), ids=lambda r: r.name)
def test_every_route_round_trips(route: Routes) -> None:
    pattern = route.value.pattern
    arm = "b" if "{arm}" in pattern else None
    service = "vision" if "{service}" in pattern else None
    key = keys.build(route, "cell-7", arm=arm, service=service)
    assert key.startswith("chessbot/@v1/cell-7/")
    parsed = keys.parse(key)
    assert (parsed.cell, parsed.route, parsed.arm, parsed.service) == ("cell-7", route, arm,
                                                                       service)


def test_wildcards_replace_placeholders() -> None:
    assert keys.wildcard(Routes.ARM_STATE) == "chessbot/@v1/cell0/robot/arm/*/state"
    assert keys.wildcard(Routes.ALIVE, "c1") == "chessbot/@v1/c1/alive/*"


@pytest.mark.parametrize(("key", "fragment"), [
    ("other/@v1/cell0/robot/ready", "does not start with"),
    ("chessbot/@v2/cell0/robot/ready", "version '@v2'"),
    ("chessbot/@v1/Cell!/robot/ready", "cell id"),
    ("chessbot/@v1/cell0/robot/arm/x/state", "arm 'x'"),
    ("chessbot/@v1/cell0/robot/fly", "no route 'robot/fly'"),
    ("chessbot/@v1/cell0", "does not start with"),
])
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
