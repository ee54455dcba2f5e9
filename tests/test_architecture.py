"""The import direction scene <- haptics <- teleop <- web, and viser only in web/."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ["scene", "haptics", "teleop", "web"]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("layer", LAYERS)
def test_packages_import_only_downward(layer: str) -> None:
    above = set(LAYERS[LAYERS.index(layer) + 1 :])
    files = sorted((ROOT / layer).rglob("*.py"))
    assert files, f"{layer}/ has no modules"
    for path in files:
        imported = _imports(path)
        assert not imported & above, f"{path.relative_to(ROOT)} imports {imported & above}"
        if layer != "web":
            assert "viser" not in imported, f"{path.relative_to(ROOT)} imports viser"
