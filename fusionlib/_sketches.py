r"""Count sketches and their circular convolution, in a range that cannot overflow.

The convolution of sketches multiplies their spectra, whose entries grow as the inputs' magnitude times
the sketch length: two float32 inputs near $10^{18}$ give spectra near $10^{19}$ and a product past
float32's $3.4 \times 10^{38}$ inside the inverse FFT, although the convolution itself ($\approx 10^{36}$)
is finite. Whether the FFT library's intermediate sums overflow there depends on its kernels, so the
same input gave a finite output on one CPU and NaN on another. Each sketch is therefore scaled by a
power of two that brings its largest entry below $1/m$ (so every spectrum entry is at most 1), and the
powers are multiplied back into the result. Scaling by a power of two is exact: wherever the plain
computation neither overflows nor underflows, the result is bit for bit the same. Eager CPU code
convolves unscaled first and takes the scaled path only when the result is not finite (see
`circular_convolution`), so the common case costs one sum more than the plain FFT.

Axis legend: ``*`` broadcast leading dims, ``d`` input features, ``m`` sketch length.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = ["circular_convolution", "count_sketch"]

_LOW_PRECISION = (torch.float16, torch.bfloat16)


def count_sketch(x: Tensor, hashes: Tensor, signs: Tensor, sketch_dim: int) -> Tensor:
    r"""Count sketch $\psi(x)_k = \sum_{j : h_j = k} s_j x_j$ (Charikar et al., 2002).

    Shape: ``x (*, d)``, ``hashes (d,)`` integer in ``[0, sketch_dim)``, ``signs (d,)`` of +-1
    -> ``(*, sketch_dim)``.
    """
    signed = x * (signs if signs.dtype == x.dtype else signs.to(x.dtype))
    out = signed.new_zeros((*x.shape[:-1], sketch_dim))
    return out.index_add_(-1, hashes, signed)


def _scale_exponent(signal: Tensor, headroom: int) -> Tensor:
    """``(*, 1)``: the integer ``t`` (as a float) with ``max |signal| * 2**-t < 2**-headroom``, clamped so
    that ``2**t`` and ``2**-t`` are normal numbers of the dtype (a row of zeros gets the lower bound)."""
    largest = signal.detach().abs().amax(dim=-1, keepdim=True)
    # floor(log2) may be off by one near a power of two; the extra 1 keeps the bound either way.
    exponent = torch.floor(torch.log2(largest)) + (2 + headroom)
    limit = -round(math.log2(torch.finfo(signal.dtype).tiny))  # 126 for float32, 1022 for float64
    return exponent.clamp(-limit, limit)


def _times_power_of_two(z: Tensor, exponents: Sequence[Tensor]) -> Tensor:
    """``z * 2**sum(exponents)`` without an intermediate overflow: the sum is applied in ``n`` steps of
    one sign, each at most the largest exponent, so every partial product lies between ``z`` and the
    result."""
    total = functools.reduce(operator.add, exponents)
    count = len(exponents)
    step = torch.floor(total / count)
    remainder = total - step * count  # in [0, count): the first `remainder` steps take one more
    for index in range(count):
        z = z * torch.exp2(step + (remainder > index).to(z.dtype))
    return z


def circular_convolution(sketches: Sequence[Tensor]) -> Tensor:
    r"""Circular convolution $\psi_1 * \dots * \psi_n$ of same-length signals, through the real FFT.

    $$\psi_1 * \dots * \psi_n = 2^{t_1 + \dots + t_n}\;
    \mathrm{FFT}^{-1}\Big(\prod_i \mathrm{FFT}\big(2^{-t_i}\psi_i\big)\Big)$$

    with per-row powers of two $2^{t_i}$ that bring each signal's largest entry below $1/m$: every spectrum
    entry is then at most 1 and the FFTs cannot overflow wherever the convolution is finite. Eager CPU calls
    convolve unscaled first and rescale only if that overflowed (the result is the same, the check a sum).
    Runs in float32 for half-precision inputs (CPU FFTs have no half-precision kernels) and returns the
    inputs' dtype. Shape: each ``(*, m)``, broadcast -> ``(*, m)``.
    """
    first = sketches[0]
    dtype, length = first.dtype, first.shape[-1]
    work = torch.float32 if dtype in _LOW_PRECISION else dtype
    signals = []
    for sketch in sketches:
        if sketch.numel() == 0:
            # MKL's FFT refuses an empty batch; the convolution of no rows is no rows, broadcast.
            return _product(sketches)
        signals.append(sketch if sketch.dtype == work else sketch.to(work))
    if first.device.type == "cpu" and not torch.compiler.is_compiling():
        # Eager CPU code convolves plainly and checks the result (one sum and a read: an overflow inside
        # the FFTs leaves an inf or NaN in the output, which IEEE arithmetic never turns back into a
        # finite number); only then is it convolved again, scaled. Compiled, exported and accelerator
        # code always takes the scaled path, which has no data-dependent branch and no host sync.
        product = torch.fft.rfft(signals[0])
        for signal in signals[1:]:
            product = product * torch.fft.rfft(signal)
        convolved = torch.fft.irfft(product, length)
        if math.isfinite(convolved.detach().sum()):
            return convolved if work is dtype else convolved.to(dtype)
    return _scaled_convolution(signals, length).to(dtype)


def _scaled_convolution(signals: Sequence[Tensor], length: int) -> Tensor:
    """The convolution with each signal scaled below ``2**-headroom``, the scales multiplied back."""
    headroom = math.ceil(math.log2(length)) if length > 1 else 0
    exponents, spectra = [], []
    for signal in signals:
        exponent = _scale_exponent(signal, headroom)
        exponents.append(exponent)
        spectra.append(torch.fft.rfft(signal * torch.exp2(-exponent), dim=-1))
    convolved = torch.fft.irfft(_product(spectra), n=length, dim=-1)
    return _times_power_of_two(convolved, exponents)


def _product(tensors: Sequence[Tensor]) -> Tensor:
    return functools.reduce(operator.mul, tensors)
