"""The loaders need the ``datasets`` extra (pandas, utm); the ffmpeg tests need ffmpeg."""

from __future__ import annotations

import pytest

from ...conftest import import_extra, require_command


@pytest.fixture(autouse=True)
def _datasets_extra():
    import_extra("pandas", "datasets")
    import_extra("utm", "datasets")


@pytest.fixture
def ffmpeg():
    """ffmpeg on PATH; CI installs it and asks for it (FUSIONLIB_REQUIRE_EXTRAS=...,ffmpeg)."""
    require_command("ffmpeg", "needs ffmpeg")
