"""What MCB's overflow-safe convolution costs: `fusionlib.functional.circular_convolution` (each sketch
scaled by a power of two before the FFT, the powers multiplied back after; in eager CPU code only when
the unscaled result overflowed, which a sum of it tells) against the unscaled convolution it replaced, side by side in one process, one thread, forward and training
step, at the BEEF (``mm_dim`` 1024) and VQA (16000) sketch lengths. Ratios above 1: the safe one is
slower. Also MCB itself against its plain formulation (dense sketch matrices, as the packages do).

    python benchmarks/range_safe_convolution.py        # about 1 min
"""

from __future__ import annotations

import functools
import operator

import torch
import torch.utils.benchmark as benchmark

import fusionlib as fl
from fusionlib.bench import reference_for
from fusionlib.functional import circular_convolution


def plain_convolution(sketches: list[torch.Tensor]) -> torch.Tensor:
    """The unscaled convolution as fusionlib computed it before (an empty-batch check, float32 for half
    precision, the spectra's product, the inverse)."""
    dtype, length = sketches[0].dtype, sketches[0].shape[-1]
    if any(s.numel() == 0 for s in sketches):
        return functools.reduce(operator.mul, sketches)
    work = torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype
    spectra = [torch.fft.rfft(s.to(work), dim=-1) for s in sketches]
    return torch.fft.irfft(functools.reduce(operator.mul, spectra), n=length, dim=-1).to(dtype)


def seconds(function, min_run_time: float = 0.4) -> float:
    timer = benchmark.Timer("function()", globals={"function": function}, num_threads=1)
    return timer.blocked_autorange(min_run_time=min_run_time).median


def step(convolve, sketches, training: bool):
    if not training:
        return lambda: convolve(sketches)

    def forward_backward() -> None:
        convolve(sketches).sum().backward()

    return forward_backward


def main() -> None:
    torch.set_num_threads(1)
    print(f"{'length':>7}{'batch':>7}  {'pass':<17}{'plain ms':>10}{'safe ms':>10}{'safe / plain':>14}")
    for length in (1024, 16000):
        for batch in (1, 16, 256):
            for training in (False, True):
                generator = torch.Generator().manual_seed(0)
                sketches = [
                    torch.randn(batch, length, generator=generator, requires_grad=training) for _ in range(2)
                ]
                with torch.set_grad_enabled(training):
                    plain = seconds(step(plain_convolution, sketches, training))
                    safe = seconds(step(circular_convolution, sketches, training))
                name = "forward+backward" if training else "forward"
                print(
                    f"{length:>7}{batch:>7}  {name:<17}{plain * 1e3:>10.3f}{safe * 1e3:>10.3f}{safe / plain:>14.2f}"
                )
    print("\nMCB against its plain formulation (dense count-sketch matrices and real FFTs), forward:")
    for dims, mm_dim in (((26, 256), 1024), ((2400, 2048), 16000)):
        fusion = fl.MCB(dims, 7, mm_dim=mm_dim).eval()
        plain_module = reference_for(fusion).eval()
        for batch in (1, 16, 256):
            inputs = [torch.randn(batch, d) for d in dims]
            with torch.no_grad():
                ours = seconds(functools.partial(fusion, *inputs))
                theirs = seconds(functools.partial(plain_module, *inputs))
            print(
                f"  {dims} mm_dim {mm_dim} batch {batch}: plain {theirs * 1e3:.3f} ms, MCB {ours * 1e3:.3f} ms, {theirs / ours:.2f}x"
            )


if __name__ == "__main__":
    main()
