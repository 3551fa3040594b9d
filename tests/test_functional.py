"""The pure functions of fusionlib.functional against plain references."""

from __future__ import annotations

import pytest
import torch

from fusionlib import functional as F
from fusionlib.testing.tolerances import rounding_tolerance


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float64])
@pytest.mark.parametrize("z", [0.0, 1e-30, -1e-30, 1e-40, -1e-13])
def test_signed_sqrt_has_finite_gradients_near_zero(z, dtype):
    x = torch.tensor([z], dtype=dtype, requires_grad=True)
    F.signed_sqrt(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    assert float(x.grad.abs().max()) <= 1.0 / 1e-12**0.5 * 1.01


def test_signed_sqrt_equals_the_plain_form_away_from_zero():
    z = torch.tensor([-4.0, -1e-6, 1e-6, 0.25, 9.0], dtype=torch.float64)
    torch.testing.assert_close(F.signed_sqrt(z), torch.sign(z) * torch.sqrt(z.abs()))
    assert float(F.signed_sqrt(torch.zeros(1))) == 0.0


def test_signed_sqrt_is_continuous_at_the_threshold():
    eps = 1e-12
    below, above = F.signed_sqrt(torch.tensor([eps * 0.999999], dtype=torch.float64)), eps**0.5
    assert abs(float(below) - above) < 1e-9


def test_half_precision_is_computed_in_float32():
    z = torch.tensor([1e-3, 4.0, -2.0], dtype=torch.bfloat16)
    expected = torch.sign(z.float()) * z.float().abs().sqrt()
    torch.testing.assert_close(F.signed_sqrt(z), expected.to(torch.bfloat16))
    assert F.l2_normalize(z).dtype == torch.bfloat16


def test_l2_normalize_acts_on_the_last_dimension_only():
    z = torch.randn(3, 4, 5, dtype=torch.float64)
    out = F.l2_normalize(z)
    torch.testing.assert_close(torch.linalg.vector_norm(out, dim=-1), torch.ones(3, 4, dtype=torch.float64))
    for i in range(3):
        for j in range(4):
            torch.testing.assert_close(out[i, j], z[i, j] / z[i, j].norm())
    assert torch.equal(F.l2_normalize(torch.zeros(2, 3)), torch.zeros(2, 3))


@pytest.mark.parametrize(
    ("dim", "chunks", "expected"),
    [(256, 5, (52, 52, 52, 52, 48)), (1600, 18, (89,) * 17 + (87,)), (1600, 20, (80,) * 20), (7, 7, (1,) * 7),
     (10, 4, (3, 3, 3, 1)), (10, 7, (2, 2, 2, 1, 1, 1, 1)), (5, 1, (5,))],
)  # fmt: skip
def test_chunk_sizes(dim, chunks, expected):
    sizes = F.chunk_sizes(dim, chunks)
    assert sizes == expected
    assert sum(sizes) == dim


@pytest.mark.parametrize("chunks", [0, 11])
def test_chunk_sizes_rejects_impossible_splits(chunks):
    with pytest.raises(ValueError, match=rf"chunks must be in \[1, dim=10\], got {chunks}"):
        F.chunk_sizes(10, chunks)


def test_size_groups_and_split_merge_round_trip():
    groups = F.size_groups((52, 52, 52, 52, 48))
    assert groups == ((4, 52), (1, 48))
    x = torch.randn(2, 3, 256)
    parts = F.split_last(x, groups)
    assert [p.shape for p in parts] == [(2, 3, 4, 52), (2, 3, 1, 48)]
    assert torch.equal(parts[0][:, :, 1], x[..., 52:104])
    assert torch.equal(F.merge_last(parts), x)


def test_rank_pool_sums_rank_as_the_slow_index():
    z = torch.randn(2, 3 * 4)
    expected = sum(z[:, r * 4 : (r + 1) * 4] for r in range(3))
    torch.testing.assert_close(F.rank_pool(z, 3), expected)


def test_factor_pool_sums_consecutive_features():
    z = torch.randn(2, 4 * 3)
    expected = torch.stack([z[:, 3 * m : 3 * m + 3].sum(-1) for m in range(4)], dim=-1)
    torch.testing.assert_close(F.factor_pool(z, 3), expected)


def test_grouped_linear_against_a_loop():
    # Weights are input-major: (chunks, in, out).
    x, weight, bias = torch.randn(2, 5, 3, 4), torch.randn(3, 4, 6), torch.randn(3, 6)
    expected = torch.stack([x[..., g, :] @ weight[g] + bias[g] for g in range(3)], dim=-2)
    torch.testing.assert_close(F.grouped_linear(x, weight, bias), expected)


@pytest.mark.parametrize(("i", "j"), [(3, 5), (5, 3)])
def test_bilinear_broadcasts_and_matches_einsum(i, j):
    x, y, weight = torch.randn(2, 4, i), torch.randn(2, 1, j), torch.randn(6, i, j)
    expected = torch.einsum("...i,oij,...j->...o", x, weight, y.expand(2, 4, j))
    torch.testing.assert_close(F.bilinear(x, y, weight), expected)


def test_count_sketch_against_a_loop():
    x = torch.randn(3, 7, dtype=torch.float64)
    hashes, signs = (
        torch.tensor([0, 2, 2, 4, 1, 0, 3]),
        torch.tensor([1.0, -1, 1, 1, -1, -1, 1], dtype=torch.float64),
    )
    expected = torch.zeros(3, 5, dtype=torch.float64)
    for j in range(7):
        expected[:, hashes[j]] += signs[j] * x[:, j]
    torch.testing.assert_close(F.count_sketch(x, hashes, signs, 5), expected)


@pytest.mark.parametrize("length", [8, 9])
def test_circular_convolution_against_the_definition(length):
    a, b, c = (torch.randn(2, length, dtype=torch.float64) for _ in range(3))
    ab = torch.stack(
        [sum(a[:, j] * b[:, (k - j) % length] for j in range(length)) for k in range(length)], -1
    )
    abc = torch.stack(
        [sum(ab[:, j] * c[:, (k - j) % length] for j in range(length)) for k in range(length)], -1
    )
    torch.testing.assert_close(F.circular_convolution([a, b]), ab)
    torch.testing.assert_close(F.circular_convolution([a, b, c]), abc)
    assert F.circular_convolution([a.bfloat16(), b.bfloat16()]).dtype == torch.bfloat16


def _convolution_by_definition(a, b):
    """Circular convolution in float64 by its sum, ``z_k = sum_j a_j b_(k - j mod m)``: the independent
    reference (a gather of ``b`` by the index ``(k - j) mod m``, no FFT)."""
    length = a.shape[-1]
    k, j = torch.arange(length)[:, None], torch.arange(length)[None, :]
    shifted = b.double()[..., (k - j) % length]  # (*, k, j)
    return (a.double()[..., None, :] * shifted).sum(-1)


@pytest.mark.parametrize("scale", [1e-30, 1e-3, 1.0, 1e12, 1e18])
def test_circular_convolution_is_finite_and_right_wherever_the_result_is_finite(scale):
    # At 1e18 the float32 spectra multiply past 3.4e38 inside the inverse FFT although the convolution
    # (about 1e37) is finite: the plain FFT gave NaN with AVX2 kernels. Scaled by powers of two, it cannot.
    length = 600
    generator = torch.Generator().manual_seed(0)
    a, b = (torch.randn(3, length, generator=generator) * scale for _ in range(2))
    a[1] = 0.0  # a row of zeros stays zero
    expected = _convolution_by_definition(a, b)
    assert torch.isfinite(expected.float()).all()
    out = F.circular_convolution([a, b])
    assert torch.isfinite(out).all()
    assert torch.equal(out[1], torch.zeros(length))
    rounding_tolerance(torch.float32, terms=length).assert_close(
        out.double(), expected, f"at scale {scale:g}"
    )


def test_the_scaled_convolution_rounds_as_the_plain_fft_does_in_range():
    # Powers of two are exact: where the plain FFT neither overflows nor underflows, the scaled path
    # (compiled, exported and accelerator code, and eager CPU code after an overflow) gives its bits.
    from fusionlib._sketches import _scaled_convolution

    generator = torch.Generator().manual_seed(1)
    for dtype in (torch.float32, torch.float64):
        a, b, c = (torch.randn(4, 64, generator=generator, dtype=dtype) * 3 for _ in range(3))
        plain = torch.fft.irfft(torch.fft.rfft(a) * torch.fft.rfft(b) * torch.fft.rfft(c), n=64)
        assert torch.equal(_scaled_convolution([a, b, c], 64), plain)
        assert torch.equal(F.circular_convolution([a, b, c]), plain)


def test_a_huge_and_a_tiny_input_convolve_without_an_intermediate_overflow():
    # 1e30 * 1e-30: each scale alone is far from float32's limits, their product is 1; the powers of two
    # are applied in steps of one sign, so no partial product leaves the range.
    generator = torch.Generator().manual_seed(2)
    a, b = torch.randn(2, 32, generator=generator) * 1e30, torch.randn(2, 32, generator=generator) * 1e-30
    expected = _convolution_by_definition(a, b)
    rounding_tolerance(torch.float32, terms=32).assert_close(
        F.circular_convolution([a, b]).double(), expected, "huge with tiny"
    )
