"""The rooms of bdlab.ablation and what they import, as docs/design.md draws
them: every import points to a lower floor (no circle, no upward import)."""

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[2]
PACKAGE = ROOT / "src" / "bdlab" / "ablation"


def _table() -> dict[str, tuple[int, set[str]]]:
    """Room -> (floor, the rooms it imports) from docs/design.md."""
    text = (ROOT / "docs" / "design.md").read_text()
    section = text.split("## The ablation package", 1)[1].split("\n## ", 1)[0]
    block = section.split("```text\n", 1)[1].split("```", 1)[0]
    header, *lines = block.splitlines()
    column = header.index("imports (rooms)")
    rooms = {}
    for line in lines:
        found = re.match(r"^(\d+)\s+(\w+)\s", line)
        if found:
            imports = line[column:].split()
            rooms[found[2]] = (int(found[1]), set(imports) - {"-"})
    return rooms


def _imports(path: Path) -> set[str]:
    """The rooms of bdlab.ablation that ``path`` imports, anywhere in it."""
    rooms = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            if name.startswith("bdlab.ablation."):
                rooms.add(name.split(".")[2])
    return rooms


def test_the_rooms_table_lists_every_module_of_the_package_once():
    assert set(_table()) == {p.stem for p in PACKAGE.glob("*.py")}


def test_each_room_imports_exactly_the_rooms_the_table_lists():
    table = _table()
    actual = {room: _imports(PACKAGE / f"{room}.py") for room in table}
    assert actual == {room: imports for room, (_, imports) in table.items()}


def test_every_import_points_to_a_lower_floor():
    table = _table()
    upward = [
        f"{room} (floor {floor}) imports {other} (floor {table[other][0]})"
        for room, (floor, imports) in table.items()
        for other in imports
        if table[other][0] >= floor
    ]
    assert not upward


def test_importing_the_package_loads_no_plotting_library():
    code = "import sys, bdlab.ablation; print('matplotlib' in sys.modules)"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "False"
