"""The folder tree is the architecture: imports point one way, from higher stages to lower.

Every ``ndp_il`` import (at module level or inside a function) is read with ``ast``; a room
may import its own package and any lower stage, never a higher one, so that, say, the DMP
layer never learns of datasets and training never depends on an evaluator.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "ndp_il"
STAGES = ["core", "dmp", "envs", "data", "models", "experts", "rl", "collection", "training",
          "evaluation", "lerobot", "studies", "cli"]
"""From the ground floor up (ARCHITECTURE.md draws the same order)."""


def room(module: str) -> str:
    """The top-level room of an ``ndp_il`` module name (``ndp_il.core.atomic`` -> core)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def imports_of(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
            if node.module == "ndp_il":
                names = [f"ndp_il.{alias.name}" for alias in node.names]
            found += [(node.lineno, n) for n in names if n.startswith("ndp_il.")]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("ndp_il.")]
    return found


def test_every_room_of_the_package_has_a_stage():
    rooms = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    loose = sorted(p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert rooms == set(STAGES), "give the new folder a stage in STAGES and ARCHITECTURE.md"
    assert loose == [], "modules live in a stage's folder, not loose at the top of ndp_il/"


def test_imports_point_from_higher_stages_to_lower_ones():
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        here = path.relative_to(PACKAGE).parts[0]
        if here not in STAGES:
            continue
        for line, module in imports_of(path):
            there = room(module)
            if there in STAGES and STAGES.index(there) > STAGES.index(here):
                wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {module}")
    assert wrong == []
