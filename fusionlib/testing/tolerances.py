r"""How closely two computations of the same formula must agree: from the dtype and the operations.

Two evaluations of one formula round differently when anything but the formula changes: another CPU's
kernels (AVX2 against AVX-512), another thread count, another batch shape (a row alone against the same
row in a batch), compiled or exported code, another library's formulation. Their difference is bounded
by the dtype's unit roundoff $u$ (half of ``torch.finfo(dtype).eps``) and the length of the sums the
formula takes, never by what one machine happened to print:

- a sum of $n$ products computed in any order has a forward error of at most
  $\gamma_n \sum_i |a_i b_i| \approx n u \sum_i |a_i b_i|$ (Higham, *Accuracy and Stability of Numerical
  Algorithms*, §3.1), so two such evaluations differ by at most $2 n u$ of the terms' scale;
- a fusion chains such sums: the bound adds over the chain, so $n$ is the total length of the sums along
  the chain (`fusion_terms` counts it from the parameters and inputs);
- a square root (the signed square root of the normalising fusions) turns an absolute error $\delta$
  near 0 into up to $\sqrt{\delta}$: the bound becomes its square root.

The comparison is relative to the result's scale (its largest magnitude): elementwise
$|a - e| \le \tau \max |e|$, with $\tau$ the bound above (times a safety factor of 2 for the operations
around the sums: biases, activations, the FFT's twiddle factors). Results that must be bit for bit the
same (a round trip through ``state_dict`` or pickle, the same call twice) are compared exactly instead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

__all__ = ["Tolerance", "fusion_terms", "fusion_tolerance", "rounding_tolerance", "unit_roundoff"]

SAFETY = 2.0
"""The factor for the operations around the sums (biases, activations, twiddle factors)."""


def unit_roundoff(dtype: torch.dtype) -> float:
    """$u$, half the gap between 1 and the next number of ``dtype``: 2**-24 for float32, 2**-53 for
    float64, 2**-8 for bfloat16."""
    if not dtype.is_floating_point:
        raise TypeError(f"unit_roundoff: dtype must be a floating-point dtype, got {dtype}")
    return torch.finfo(dtype).eps / 2


@dataclass(frozen=True)
class Tolerance:
    """``bound``: the largest difference allowed, as a fraction of the expected result's scale."""

    bound: float
    why: str

    def assert_close(
        self, actual: Tensor, expected: Tensor, what: str, *, scale: float | None = None
    ) -> None:
        """Every ``|actual - expected| <= bound * scale`` (``scale``: ``max |expected|``, at least the
        smallest normal number), NaN where ``expected`` is NaN; the message names ``what`` and the bound."""
        __tracebackhide__ = True
        if scale is None:
            finite = expected.detach()[torch.isfinite(expected.detach())]
            scale = float(finite.abs().max()) if finite.numel() else 1.0
            scale = max(scale, torch.finfo(torch.float32).tiny)
        torch.testing.assert_close(
            actual,
            expected,
            rtol=0.0,
            atol=self.bound * scale,
            equal_nan=True,
            msg=lambda message: (
                f"{what}: {message}\n(allowed: {self.bound:.3g} of the scale {scale:.3g}; {self.why})"
            ),
        )


def rounding_tolerance(
    dtype: torch.dtype, *, terms: int = 1, roundings: int = 0, square_root: bool = False
) -> Tolerance:
    r"""The tolerance between two roundings of one formula computed in ``dtype``.

    $\tau = 2 \cdot 2\,(n\,u_a + k\,u)$, or $\sqrt{\tau}$ after a square root: ``terms`` ($n$) is the
    length of the sums along the formula's longest chain, accumulated in $u_a$ (float32's for half
    precision, whose kernels accumulate in float32, else the dtype's own), and ``roundings`` ($k$) the
    number of times a value is rounded to ``dtype`` along the chain (each input, weight and stage output
    of a half-precision computation).

    >>> import torch
    >>> rounding_tolerance(torch.float64, terms=1000).bound
    4.440892098500626e-13
    """
    if terms < 1 or roundings < 0:
        raise ValueError(
            f"rounding_tolerance: terms must be at least 1 and roundings at least 0, got {terms} and {roundings}"
        )
    accumulation = torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype
    bound = SAFETY * 2 * (terms * unit_roundoff(accumulation) + roundings * unit_roundoff(dtype))
    why = f"{dtype} (u = {unit_roundoff(dtype):.3g}), sums of {terms} terms, {roundings} roundings"
    if square_root:
        bound, why = math.sqrt(bound), why + ", then a square root"
    return Tolerance(min(bound, 1.0), why)


def fusion_terms(fusion: nn.Module, input_dims: Sequence[int] | None = None) -> int:
    r"""A bound on the terms summed along a fusion's longest chain: each input's features, and every
    parameter of shape ``(o, ...)``, which contracts at most ``numel / o`` terms per output (a full
    bilinear weight ``(o, i, j)`` its $i j$; a count sketch's convolution rounds as an FFT, a few
    $\log_2 m$ operations deep, well inside its output layer's $m$).

    >>> import fusionlib as fl
    >>> fusion_terms(fl.MLB((6, 9), 5, mm_dim=16))
    46
    """
    dims = tuple(input_dims if input_dims is not None else getattr(fusion, "input_dims", ()))
    terms = max(sum(dims), 1)
    for parameter in fusion.parameters():
        if parameter.dim() >= 2:
            terms += parameter.numel() // parameter.shape[0]
    return terms


def fusion_tolerance(fusion: nn.Module, dtype: torch.dtype, *, square_root: bool = True) -> Tolerance:
    """`rounding_tolerance` for ``fusion`` computed in ``dtype``: `fusion_terms` terms, and a rounding for
    each input, each parameter and the output. ``square_root`` defaults to True: a check that does not
    know where a fusion takes square roots allows for one."""
    roundings = len(getattr(fusion, "input_dims", ())) + len(list(fusion.parameters())) + 1
    return rounding_tolerance(dtype, terms=fusion_terms(fusion), roundings=roundings, square_root=square_root)
