"""Shared fixtures: hypothesis profiles, a seeded RNG per test, and the extras CI asks for."""

from __future__ import annotations

import importlib
import os
import shutil
import tempfile

# torch.compile caches the C++ it generates for this CPU's vector ISA; run again with another CPU's
# kernels (ATEN_CPU_CAPABILITY), it must not reuse that code, which the other ISA's headers cannot build.
# One inductor cache per capability (inductor reads the variable each time it opens its cache).
if "ATEN_CPU_CAPABILITY" in os.environ and "TORCHINDUCTOR_CACHE_DIR" not in os.environ:
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = os.path.join(
        tempfile.gettempdir(), f"torchinductor-{os.environ['ATEN_CPU_CAPABILITY']}-{os.getuid()}"
    )

import pytest
import torch
from hypothesis import HealthCheck, settings

settings.register_profile("dev", deadline=None, max_examples=40)
settings.register_profile(
    "ci", deadline=None, max_examples=40, derandomize=True, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)  # fmt: skip
settings.load_profile("ci" if os.environ.get("CI") else "dev")

# Extras that must be installed: a comma-separated list in FUSIONLIB_REQUIRE_EXTRAS (CI sets "onnx").
REQUIRED_EXTRAS = {e.strip() for e in os.environ.get("FUSIONLIB_REQUIRE_EXTRAS", "").split(",") if e.strip()}


def import_extra(module: str, extra: str):
    """Import a module of an optional extra: skip the test if absent, fail if CI asked for the extra."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError:
        if extra in REQUIRED_EXTRAS:
            pytest.fail(f"the {extra!r} extra was requested but {module!r} is not installed")
        pytest.skip(f"needs the {extra!r} extra ({module})")


def require_command(command: str, why: str) -> None:
    """Skip unless ``command`` is on PATH; fail instead when CI listed it in FUSIONLIB_REQUIRE_EXTRAS."""
    if shutil.which(command) is None:
        if command in REQUIRED_EXTRAS:
            pytest.fail(f"{command} was requested but is not on PATH")
        pytest.skip(why)


@pytest.fixture(autouse=True)
def seeded_rng():
    """Every test starts from the same RNG state and leaves the global one untouched."""
    with torch.random.fork_rng():
        torch.manual_seed(0)
        yield
