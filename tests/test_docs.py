"""The project documents itself: its Markdown links stay inside the project, and every option
run_all.sh takes is in docs/ARCHITECTURE.md."""

from __future__ import annotations

import argparse
import re

from services.conductor.__main__ import build_parser as conductor_parser
from services.match.options import build_parser as orchestrator_parser
from tests.conftest import ROOT

LINK = re.compile(r"\]\(([^)#\s]+)[^)]*\)")


def test_links_stay_inside_the_project() -> None:
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = doc.read_text()
        assert "../shared" not in text and "/work/" not in text, doc
        for target in LINK.findall(text):
            if re.match(r"^[a-z]+://", target):
                continue
            resolved = (doc.parent / target).resolve()
            assert resolved.is_relative_to(ROOT), f"{doc.name} links outside: {target}"


def _long_options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for action in parser._actions for o in action.option_strings if o.startswith("--")}


def test_every_run_all_option_is_documented() -> None:
    # run_all.sh execs the orchestrator, which passes what it does not know to the conductor.
    names = _long_options(orchestrator_parser()) | _long_options(conductor_parser())
    names -= {
        "--help",
        "--check",
        "--ready-timeout",
        "--robot-url",
        "--restarts-log",
        "--listen",
        "--mode",
    }  # internal to run_all and the services
    doc = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    missing = sorted(n for n in names if f"`{n}" not in doc)
    assert names and not missing, missing
