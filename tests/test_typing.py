"""What a type checker reads: ``mypy --strict`` accepts a typed user's model, and rejects the same file
with a misspelt class, a misspelt option or an option of the wrong type (the constructors' options are
typed through `typing.dataclass_transform`, the classes exported statically)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from .conftest import import_extra

USER_FILE = Path(__file__).parent / "typing" / "user_model.py"

MISTAKES = {
    "misspelt_class": (
        "fl.MLB((question_dim, image_dim), answers, mm_dim=64",
        "fl.MBL((question_dim, image_dim), answers, mm_dim=64",
        r'Module has no attribute "MBL"',
    ),
    "misspelt_option": (
        "mm_dim=32, chunks=4, rank=3",
        "mm_dimm=32, chunks=4, rank=3",
        r'Unexpected keyword argument "mm_dimm" for "BLOCK"; did you mean "mm_dim"\?',
    ),
    "wrong_type": (
        "chunks=2, mm_dim=16",
        'chunks=2, mm_dim="wide"',
        r'Argument "mm_dim" to "BLOCK" has incompatible type "str"; expected "int"',
    ),
}


@pytest.fixture(scope="module")
def mypy_report(tmp_path_factory):
    """One ``mypy --strict`` run over the user's file and its three mistaken copies: file -> errors."""
    api = import_extra("mypy.api", "lint")
    folder = tmp_path_factory.mktemp("typed")
    source = USER_FILE.read_text()
    files = {"user_model": folder / "user_model.py"}
    files["user_model"].write_text(source)
    for name, (right, wrong, _) in MISTAKES.items():
        assert source.count(right) == 1, f"the user's file no longer has {right!r}"
        files[name] = folder / f"{name}.py"
        files[name].write_text(source.replace(right, wrong))
    stdout, stderr, _ = api.run(["--strict", "--no-incremental", "--cache-dir", str(folder / ".cache"), *map(str, files.values())])  # fmt: skip
    assert "error: " in stdout or "Success" in stdout, f"mypy did not run: {stdout}{stderr}"
    return {
        name: [line for line in stdout.splitlines() if line.startswith(str(path))]
        for name, path in files.items()
    }


def test_mypy_accepts_the_typed_users_model(mypy_report):
    assert mypy_report["user_model"] == []


@pytest.mark.parametrize("mistake", sorted(MISTAKES))
def test_mypy_rejects_each_mistake(mypy_report, mistake):
    errors = mypy_report[mistake]
    expected = MISTAKES[mistake][2]
    assert any(re.search(expected, line) for line in errors), f"expected {expected!r}, mypy said {errors}"
    assert len(errors) == 1, f"one mistake, one error: {errors}"
