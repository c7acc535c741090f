"""The full-board read's pure parts (services/vision/board_read.py): the types made a position
that can stand, at the least cost."""

from __future__ import annotations

import chess

from services.vision.board_read import plausible

P, N, B, R, Q, K = (chess.PAWN, chess.KNIGHT, chess.BISHOP, chess.ROOK, chess.QUEEN, chess.KING)


def _costs(**cheapest: tuple[bool, int, int]) -> dict[int, tuple[bool, dict[int, float]]]:
    """square name -> (colour, cheapest type, second type): cost 0, 1 and 5 for the rest."""
    out = {}
    for name, (color, first, second) in cheapest.items():
        c = {t: 5.0 for t in (P, N, B, R, Q, K)}
        c[first], c[second] = 0.0, 1.0
        out[chess.parse_square(name)] = (color, c)
    return out


def _symbols(pick: dict[int, chess.Piece]) -> dict[str, str]:
    return {chess.square_name(s): p.symbol() for s, p in pick.items()}


def test_each_square_takes_its_cheapest_type_when_the_position_can_stand() -> None:
    got = plausible(_costs(e1=(True, K, Q), e8=(False, K, Q), d4=(True, N, B)))
    assert _symbols(got) == {"e1": "K", "e8": "k", "d4": "N"}


def test_a_side_without_a_king_gets_the_cheapest_one() -> None:
    costs = _costs(e1=(True, K, Q), e8=(False, Q, K), d8=(False, Q, R))
    assert _symbols(plausible(costs))["e8"] == "k"


def test_two_kings_of_a_side_keep_the_one_that_costs_most_to_change() -> None:
    costs = _costs(e1=(True, K, Q), g1=(True, K, N), e8=(False, K, Q))
    costs[chess.G1][1][N] = 0.2  # g1 is nearly a knight too
    assert _symbols(plausible(costs)) == {"e1": "K", "g1": "N", "e8": "k"}


def test_no_pawn_stands_on_its_first_or_last_rank() -> None:
    got = plausible(_costs(e1=(True, K, Q), e8=(False, K, Q), a8=(True, P, R), h1=(False, P, B)))
    assert _symbols(got)["a8"] == "R" and _symbols(got)["h1"] == "b"


def test_no_more_pieces_of_a_type_than_the_start_set_and_the_missing_pawns_allow() -> None:
    pawns = {f"{f}2": (True, P, B) for f in "abcdefgh"}
    costs = _costs(
        e1=(True, K, Q),
        e8=(False, K, Q),
        b3=(True, N, P),
        c3=(True, N, B),
        d3=(True, N, R),
        **pawns,
    )
    costs[chess.D3][1][R] = 0.5  # of the three knights d3 is the cheapest to change
    got = _symbols(plausible(costs))
    assert sorted(got[s] for s in ("b3", "c3", "d3")) == ["N", "N", "R"] and got["d3"] == "R"
    # With a pawn missing, one knight may be a promoted one.
    del costs[chess.H2]
    assert sorted(_symbols(plausible(costs))[s] for s in ("b3", "c3", "d3")) == ["N", "N", "N"]
