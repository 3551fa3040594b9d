"""METEOR runs Java: its tests need the ``java`` command (CI asks for it with FUSIONLIB_REQUIRE_EXTRAS=...,java)."""

from __future__ import annotations

import shutil

import pytest

from ...conftest import REQUIRED_EXTRAS


@pytest.fixture
def java():
    if shutil.which("java") is None:
        if "java" in REQUIRED_EXTRAS:
            pytest.fail("java was requested but is not on PATH")
        pytest.skip("METEOR needs Java")
