"""The driving example's folders are its pipeline: every import points to the same folder or an earlier one."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "examples" / "driving"
LAYERS = ("world", "data", "model", "training", "evaluation", "studies", "captions", "cli")


def imports_of(path: Path, root: Path = PACKAGE) -> list[tuple[int, str]]:
    """``(line, module)`` of every import inside the example, as a dotted name under examples.driving."""
    package = list(path.relative_to(root).parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
            if node.level - 1 > len(package):
                continue  # above examples.driving (examples.fusion_settings)
            found.append((node.lineno, ".".join([*base, *([node.module] if node.module else [])])))
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("examples.driving."):
            found.append((node.lineno, node.module.removeprefix("examples.driving.")))
    return found


def layer_of(module: str) -> int:
    top = module.split(".")[0]
    if top not in LAYERS:
        raise AssertionError(f"{module!r} is in no layer folder ({', '.join(LAYERS)})")
    return LAYERS.index(top)


def test_every_module_is_in_a_layer_folder():
    loose = [p.name for p in PACKAGE.glob("*.py") if p.name not in ("__init__.py", "__main__.py")]
    assert loose == []
    assert sorted(p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__") == sorted(
        LAYERS
    )


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_one_way(path):
    relative = path.relative_to(PACKAGE)
    if len(relative.parts) == 1:
        return  # the package's __init__ and __main__ stand above every layer
    own = layer_of(relative.parts[0])
    backwards = [
        f"{relative}:{line} imports {module}" for line, module in imports_of(path) if layer_of(module) > own
    ]
    assert backwards == []


def test_the_check_sees_a_backward_import(tmp_path):
    # A world module importing the model, relatively or not, is found and placed above it.
    probe = tmp_path / "world" / "probe.py"
    probe.parent.mkdir()
    probe.write_text(
        "from ..model.driving import DrivingModel\nfrom examples.driving.cli.parser import main\n"
        "from . import labels\nfrom ...fusion_settings import settings_for\n"
    )
    found = imports_of(probe, root=tmp_path)
    assert found == [(1, "model.driving"), (2, "cli.parser"), (3, "world")]
    assert [layer_of(module) for _, module in found] == [2, 7, 0]
