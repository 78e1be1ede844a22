"""The shape of the code: no function of src/ longer than 80 lines (its docstring aside: a command's is its
--help) unless it says why (a comment ``# long:`` in its body)."""

import ast
from pathlib import Path

import failmem

ROOT = Path(failmem.__file__).parent
MAX_LINES = 80


def long_functions(root: Path, limit: int = MAX_LINES) -> list[str]:
    found = []
    for path in sorted(root.rglob("*.py")):
        source = path.read_text()
        lines = source.splitlines()
        for node in ast.walk(ast.parse(source)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            body = node.body
            has_doc = isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant)
            doc = body[0].end_lineno - body[0].lineno + 1 if has_doc and isinstance(body[0].value.value, str) else 0
            length = node.end_lineno - node.lineno + 1 - doc
            said = any("# long:" in line for line in lines[node.lineno - 1 : node.end_lineno])
            if length > limit and not said:
                found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({length} lines)")
    return found


def test_no_function_is_longer_than_80_lines():
    assert long_functions(ROOT) == []


def test_the_check_finds_a_long_function(tmp_path):
    long_one = "def f():\n    '''doc'''\n" + "    x = 1\n" * 81
    said_why = "\n\ndef g():\n    # long: why\n" + "    x = 1\n" * 90
    (tmp_path / "m.py").write_text(long_one + said_why)
    assert long_functions(tmp_path) == [f"{tmp_path.name}/m.py:1 f (82 lines)"]
