"""The package's module contract: each module lists what it exports (``__all__``), and no module
imports another's private (``_name``) names. Read from the source (ast): no ROS needed."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "spanmorph_ros"
MODULES = sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__main__.py")


def _name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _top_level(tree: ast.Module) -> set[str]:
    """Names bound at module level: definitions, assignments and imports."""
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names.update(t.id for t in targets if isinstance(t, ast.Name))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def _exported(tree: ast.Module) -> list[str] | None:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            return list(ast.literal_eval(node.value))
    return None


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_a_module_that_defines_public_names_lists_them_in_all(path: Path) -> None:
    tree = ast.parse(path.read_text())
    defined = {n.name for n in tree.body
               if isinstance(n, (ast.FunctionDef, ast.ClassDef)) and not n.name.startswith("_")}
    exported = _exported(tree)
    if not defined and exported is None:
        return  # a package marker or a script: nothing to export
    assert exported is not None, f"{_name(path)} defines public names but has no __all__"
    missing = sorted(set(exported) - _top_level(tree))
    assert not missing, f"{_name(path)}.__all__ names what it does not define: {missing}"
    unlisted = sorted(defined - set(exported))
    assert not unlisted, f"{_name(path)}: public but not in __all__: {unlisted}"


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_no_module_imports_a_private_name_of_another(path: Path) -> None:
    private = [(node.module, alias.name) for node in ast.walk(ast.parse(path.read_text()))
               if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("spanmorph_ros")
               for alias in node.names if alias.name.startswith("_")]
    assert not private, f"{_name(path)} imports private names: {private}"
