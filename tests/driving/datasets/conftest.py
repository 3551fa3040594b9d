"""The loaders need the ``datasets`` extra (pandas, utm); the ffmpeg tests need ffmpeg."""

from __future__ import annotations

import shutil

import pytest

from ...conftest import REQUIRED_EXTRAS, import_extra


@pytest.fixture(autouse=True)
def _datasets_extra():
    import_extra("pandas", "datasets")
    import_extra("utm", "datasets")


@pytest.fixture
def ffmpeg():
    """ffmpeg on PATH; CI installs it and asks for it (FUSIONLIB_REQUIRE_EXTRAS=...,ffmpeg)."""
    if shutil.which("ffmpeg") is None:
        if "ffmpeg" in REQUIRED_EXTRAS:
            pytest.fail("ffmpeg was requested but is not on PATH")
        pytest.skip("needs ffmpeg")
