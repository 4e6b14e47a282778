"""The package layout, read from the imports: stages stand on each other, nothing imports upwards or in a cycle.

Stages, lowest first: the base modules (``carbc.files``, ``carbc.config``), ``sim``,
``demos``, ``evaluation``, ``learning``, ``reports``; the commands (``carbc/<command>.py``
and the ``bench`` package) stand on all of them. Every import in the source is counted,
those inside functions too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "carbc"
STAGES = {"files": 0, "config": 0, "sim": 1, "demos": 2, "evaluation": 3, "learning": 4, "improvement": 5, "reports": 5}
COMMAND = 6  # carbc/<command>.py and carbc/bench/


def _unit(module: str) -> str:
    """The package (``carbc.sim``) or top-level module (``carbc.train``) a module belongs to."""
    return ".".join(module.split(".")[:2])


def _stage(unit: str) -> int:
    return STAGES.get(unit.split(".")[1], COMMAND)


def _imports() -> dict[str, set[str]]:
    """``carbc`` unit -> the other ``carbc`` units its modules import."""
    edges: dict[str, set[str]] = {}
    for file in PACKAGE.rglob("*.py"):
        parts = file.relative_to(PACKAGE.parent).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if module == "carbc":
            continue
        unit, imported = _unit(module), set()
        for node in ast.walk(ast.parse(file.read_text(), str(file))):
            if isinstance(node, ast.Import):
                imported |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
        edges.setdefault(unit, set()).update(
            _unit(name) for name in imported if name.startswith("carbc.") and _unit(name) != unit
        )
    return edges


def test_the_stages_are_the_packages_there_are():
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()} - {"bench"}
    modules = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__", "__main__"}
    assert packages <= set(STAGES), packages - set(STAGES)
    assert {"files"} <= modules


@pytest.mark.parametrize("unit", sorted(_imports()))
def test_no_stage_imports_a_stage_above_it(unit):
    above = sorted(other for other in _imports()[unit] if _stage(other) > _stage(unit))
    if _stage(unit) == COMMAND:
        above = []  # a command may use another command's entry function (DAgger trains)
    assert not above, f"{unit} (stage {_stage(unit)}) imports {above}"


def test_no_cycle_between_packages():
    edges = _imports()

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        return any(n == goal or (n not in seen and reaches(n, goal, seen | {n})) for n in edges.get(start, ()))

    cycles = sorted(unit for unit in edges if reaches(unit, unit, {unit}))
    assert not cycles, f"these take part in an import cycle: {cycles}"


def test_the_evaluation_stage_never_imports_learning():
    assert not {u for u in _imports()["carbc.evaluation"] if _stage(u) >= STAGES["learning"]}
