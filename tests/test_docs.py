"""The project documents itself: its Markdown links stay inside the project, and every option
run_all.sh takes is in docs/ARCHITECTURE.md."""

from __future__ import annotations

import re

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


def test_every_run_all_option_is_documented() -> None:
    script = (ROOT / "deploy" / "run_all.sh").read_text()
    conductor = (ROOT / "services" / "conductor" / "__main__.py").read_text()
    options = set(re.findall(r"^\s+(?:-h\|)?((?:--[a-z-]+\|?)+)\)", script, re.M))
    names = {o for group in options for o in group.split("|")}
    names |= set(re.findall(r'add_argument\("(--[a-z-]+)"', conductor))
    names -= {"--help", "--check", "--ready-timeout", "--robot-url"}  # internal to run_all
    doc = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    missing = sorted(n for n in names if f"`{n}" not in doc)
    assert names and not missing, missing
