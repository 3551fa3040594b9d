"""METEOR runs Java: its tests need the ``java`` command (CI asks for it with FUSIONLIB_REQUIRE_EXTRAS=...,java)."""

from __future__ import annotations

import pytest

from ...conftest import require_command


@pytest.fixture
def java():
    require_command("java", "METEOR needs Java")
