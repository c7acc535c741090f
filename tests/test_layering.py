"""No service imports another service's package: each is its own process, and what they share
lives in services/common and schemas (they talk over the bus)."""

from __future__ import annotations

import ast
from pathlib import Path

SERVICES = Path(__file__).parent.parent / "services"
ALLOWED: set[tuple[str, str]] = set()
"""None: the orchestrator (services/match) starts conductors and reads the options it shares
with them from services/common/run_options.py."""


def _imported_packages(path: Path) -> set[str]:
    """The `services.<package>` names a module imports, anywhere in it."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = (
            [alias.name for alias in node.names]
            if isinstance(node, ast.Import)
            else [node.module or ""]
            if isinstance(node, ast.ImportFrom) and not node.level
            else []
        )
        for name in names:
            parts = name.split(".")
            if parts[0] == "services" and len(parts) > 1:
                found.add(parts[1])
            if isinstance(node, ast.ImportFrom) and name == "services":
                found.update(alias.name for alias in node.names)
    return found


def test_no_service_imports_another() -> None:
    packages = [p for p in SERVICES.iterdir() if (p / "__init__.py").is_file()]
    assert {"common", "sim", "planner"} <= {p.name for p in packages}
    crossing = sorted(
        f"{path.relative_to(SERVICES.parent)} imports services.{other}"
        for package in packages
        if package.name != "common"
        for path in package.rglob("*.py")
        for other in _imported_packages(path)
        if other not in (package.name, "common") and (package.name, other) not in ALLOWED
    )
    assert not crossing, crossing
    common = sorted(
        str(path)
        for path in (SERVICES / "common").rglob("*.py")
        if _imported_packages(path) - {"common"}
    )
    assert not common, common
