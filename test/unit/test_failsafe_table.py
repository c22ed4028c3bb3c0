"""docs/failsafe.md, the table of bad inputs and faults: every row names a test that exists.

The table's contract (issue: fail-safe under every input) is that each bad input and fault has an
expected outcome and a test that holds it. This reads the test column of every row and checks that
the file exists and defines the named test function (or class and method); a parametrized id's
``[...]`` part is the case, so the function must be parametrized.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TABLE = ROOT / "docs" / "failsafe.md"
TEST_ID = re.compile(r"`?(test/[\w/]+\.py)::([\w:]+)(\[.*\])?`?")


def rows() -> list[list[str]]:
    """The table rows (cells stripped), header and separator left out."""
    out = []
    for line in TABLE.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and len(cells) == 4 and not set(cells[0]) <= {"-", ":"} \
                and cells[3] != "test":
            out.append(cells)
    return out


def definitions(path: Path) -> dict[str, ast.FunctionDef | ast.AsyncFunctionDef]:
    """Test functions of a file by ``name`` and ``Class::name``."""
    tree = ast.parse(path.read_text())
    found: dict[str, ast.FunctionDef | ast.AsyncFunctionDef] = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            found[node.name] = node
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    found[f"{node.name}::{item.name}"] = item
    return found


def parametrized(func: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    return any("parametrize" in ast.unparse(d) for d in func.decorator_list)


def test_the_table_covers_at_least_the_issue_s_inputs_and_faults():
    table = rows()
    faults = [r for r in table if r[0].startswith("fault")]
    assert len(table) - len(faults) >= 160
    assert len(faults) >= 11


def test_every_row_names_a_test_that_exists():
    cache: dict[Path, dict] = {}
    missing = []
    for area, what, outcome, test in rows():
        match = TEST_ID.fullmatch(test)
        assert match, f"row {area} / {what}: test column {test!r} is not file::name"
        path, name, case = ROOT / match[1], match[2], match[3]
        if path not in cache:
            cache[path] = definitions(path) if path.is_file() else {}
        func = cache[path].get(name)
        if func is None or (case and not parametrized(func)):
            missing.append(test)
        assert outcome, f"row {area} / {what}: no expected outcome"
    assert not missing, f"{len(missing)} rows name no such test: {missing[:5]}"
