"""The layers: exporters -> wildlift -> store, and store imports neither."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"store": {"wildlift", "exporters"}, "wildlift": {"exporters"}, "exporters": set()}


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_point_one_way(package):
    offenders = {
        str(path.relative_to(ROOT)): sorted(_imports(path) & FORBIDDEN[package])
        for path in (ROOT / package).rglob("*.py")
        if _imports(path) & FORBIDDEN[package]
    }
    assert offenders == {}


def test_each_package_ships_type_information():
    for package in FORBIDDEN:
        assert (ROOT / package / "py.typed").exists()


def _private_imports(path: Path) -> list[str]:
    """``module.name`` for every private name (one leading underscore) that ``path``
    imports from another module of the project."""
    out = []
    aliases = _module_aliases(path)
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] not in FORBIDDEN:
                continue
            out += [f"{node.module}.{a.name}" for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_") \
                and not node.attr.startswith("__") and isinstance(node.value, ast.Name) \
                and node.value.id in aliases:
            out.append(f"{node.value.id}.{node.attr}")
    return out


def _module_aliases(path: Path) -> set[str]:
    """Names under which ``path`` imports a project module (``from wildlift import reads``,
    ``import store.base as base``)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {a.asname or a.name for a in node.names
                      if a.name.split(".")[0] in FORBIDDEN}
        elif isinstance(node, ast.ImportFrom) and node.module \
                and node.module.split(".")[0] in FORBIDDEN:
            names |= {a.asname or a.name for a in node.names}
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_module_reaches_into_another_modules_private_names(package):
    # What another module needs is public API in the layer where it belongs.
    offenders = {str(path.relative_to(ROOT)): found
                 for path in (ROOT / package).rglob("*.py")
                 if (found := _private_imports(path))}
    assert offenders == {}


def test_the_private_name_check_sees_both_forms(tmp_path):
    sample = tmp_path / "sample.py"
    sample.write_text("from wildlift.rt.service import _load\nfrom wildlift import reads\n"
                      "reads._secret\n")
    assert _private_imports(sample) == ["wildlift.rt.service._load", "reads._secret"]
