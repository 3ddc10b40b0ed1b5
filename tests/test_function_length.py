"""No function in src/bdlab is longer than MAX_LINES (issue 47): a longer one
is split into named steps, each a function of its own."""

import ast
from pathlib import Path

import bdlab

MAX_LINES = 60
"""The most lines a function may take, from its ``def`` to its last line,
decorators and its docstring not counted (STYLE.md asks for Args/Returns/Raises
sections with shapes: documentation is not length to split)."""

SRC = Path(bdlab.__file__).parent

ALLOWED: set[str] = set()
"""``<file>:<qualified name>`` of the functions allowed over MAX_LINES."""


def _docstring_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """The lines of ``node``'s docstring (0 when it has none)."""
    first = node.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
        if isinstance(first.value.value, str):
            return first.end_lineno - first.lineno + 1
    return 0


def _functions(tree: ast.AST, prefix: str = ""):
    """(qualified name, lines) of every function in ``tree``, nested ones and
    methods included (``Runner.run``, ``outer.inner``)."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            name = prefix + node.name
            yield name, node.end_lineno - node.lineno + 1 - _docstring_lines(node)
            yield from _functions(node, name + ".")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, prefix + node.name + ".")
        else:
            yield from _functions(node, prefix)


def long_functions(root: Path = SRC) -> dict[str, int]:
    """``{'<file>:<qualified name>': lines}`` of the functions under ``root``
    longer than MAX_LINES, files named from ``root``'s parent."""
    found = {}
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        where = path.relative_to(root.parent).as_posix()
        for name, lines in _functions(tree):
            if lines > MAX_LINES:
                found[f"{where}:{name}"] = lines
    return found


def test_no_function_is_longer_than_max_lines():
    long = long_functions()
    too_long = {k: v for k, v in long.items() if k not in ALLOWED}
    assert not too_long, (
        f"functions over {MAX_LINES} lines (split each into named steps): "
        + ", ".join(f"{k} ({v} lines)" for k, v in sorted(too_long.items()))
    )
    no_longer = sorted(ALLOWED - set(long))
    assert not no_longer, (
        f"ALLOWED names functions no longer over {MAX_LINES} lines (or gone): "
        f"{', '.join(no_longer)}; remove them from the list"
    )


def test_the_count_sees_methods_and_nested_functions(tmp_path):
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_LINES))
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "m.py").write_text(
        f"def short():\n    pass\n\ndef flat():\n{body}\n"
        f"class C:\n    def method(self):\n{body.replace('    ', '        ')}\n"
        f"def outer():\n    def inner():\n{body.replace('    ', '        ')}"
        "    return inner\n"
    )
    assert long_functions(package) == {
        "pkg/m.py:flat": MAX_LINES + 1,
        "pkg/m.py:C.method": MAX_LINES + 1,
        "pkg/m.py:outer": MAX_LINES + 3,
        "pkg/m.py:outer.inner": MAX_LINES + 1,
    }


def test_a_docstring_does_not_count_but_code_after_it_does(tmp_path):
    lines = [f"    x{i} = {i}\n" for i in range(MAX_LINES)]
    body, short = "".join(lines), "".join(lines[:-1])
    doc = '    """' + "\n".join(["A long docstring."] * 30) + '"""\n'
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "m.py").write_text(
        f"def documented():\n{doc}{short}\n"
        f"def long():\n{doc}{body}"
    )
    assert long_functions(package) == {"pkg/m.py:long": MAX_LINES + 1}
