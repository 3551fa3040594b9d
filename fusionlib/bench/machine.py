"""What the benchmark ran on: CPU, instruction sets, torch build, threads, and the measured GEMM peak."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

import torch

ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16")


def cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def has_amx() -> bool:
    """Whether this CPU has AMX tiles with bf16 (oneDNN then runs bf16 matrix multiplies on them)."""
    return {"amx_tile", "amx_bf16"} <= cpu_flags()


def describe_machine() -> dict[str, Any]:
    flags = cpu_flags()
    return {
        "cpu": cpu_model(),
        "logical_cores": os.cpu_count(),
        "isa": [flag for flag in ISA_FLAGS if flag in flags],
        "amx_bf16": has_amx(),
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def gemm_peak(dtype: torch.dtype, threads: int, size: int = 2048, min_run_time: float = 0.5) -> float:
    """GFLOP/s of a ``size``-cubed matrix multiply at ``threads`` threads: the machine's practical peak."""
    from torch.utils.benchmark import Timer

    a = torch.randn(size, size, dtype=dtype)
    b = torch.randn(size, size, dtype=dtype)
    timer = Timer("torch.mm(a, b)", globals={"a": a, "b": b, "torch": torch}, num_threads=threads)
    median = timer.blocked_autorange(min_run_time=min_run_time).median
    return 2 * size**3 / median / 1e9
