"""Every fusion against a float64 reference built from its paper's equation (see references.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fusionlib as fl

from .references import (
    affine_matrix,
    apply_tensor,
    augment,
    change_modes,
    linear_rows,
    rank_core,
    signed_sqrt_l2,
)

LEADING = [[(5,), (5,)], [(2, 3), (2, 1)], [(), (4,)]]


def inputs_for(dims, leading, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return [
        torch.randn(*shape, d, generator=generator, dtype=torch.float64) for shape, d in zip(leading, dims)
    ]


def cat_last(parts):
    """Concatenate on the last dim after broadcasting the leading dims."""
    shape = torch.broadcast_shapes(*(p.shape[:-1] for p in parts))
    return torch.cat([p.expand(*shape, p.shape[-1]) for p in parts], dim=-1)


def output_layer(fusion, z):
    return z @ fusion.linear_out.weight.T + fusion.linear_out.bias


def normalize_and_output(fusion, chunks):
    """The chunked fusions' tail: normalise per chunk or after concatenation, then the output layer."""
    if fusion.normalize and fusion.pos_norm == "before_cat":
        chunks = [signed_sqrt_l2(z) for z in chunks]
    z = cat_last(chunks)
    if fusion.normalize and fusion.pos_norm == "after_cat":
        z = signed_sqrt_l2(z)
    return output_layer(fusion, z)


def chunk_params(chunked):
    """Per chunk (in order) the ``(weight, bias)`` of a ChunkedLinear / ChunkedBilinear."""
    # ChunkedLinear stores its weights input-major, (chunks, in, out): turned back to (out, in) here.
    pairs = [(w[i], b[i]) for w, b in zip(chunked.weights, chunked.biases) for i in range(w.shape[0])]
    return [(w.T if w.dim() == 2 else w, b) for w, b in pairs]


def projection_matrices(fusion, n):
    linears = fusion.projections.linears
    return [
        affine_matrix(linears[min(i, len(linears) - 1)].weight, linears[min(i, len(linears) - 1)].bias)
        for i in range(n)
    ]


def block_reference(fusion, inputs):
    """z_c = D_c x_1 x_2 (x_3): the block-diagonal core, chunk by chunk, from the projected inputs."""
    n, rank = len(inputs), fusion.rank
    projections = projection_matrices(fusion, n)
    merges = [chunk_params(fusion.merges[min(i, len(fusion.merges) - 1)]) for i in range(n)]
    chunks, offset = [], 0
    for c, size in enumerate(fusion.chunk_sizes):
        rows = [*range(offset, offset + size), fusion.mm_dim]  # this chunk's features and the 1
        core = rank_core([linear_rows(*merges[i][c]) for i in range(n)], rank)
        tensor = change_modes(core, [p[rows] for p in projections])
        chunks.append(apply_tensor(tensor, [augment(x) for x in inputs]))
        offset += size
    return normalize_and_output(fusion, chunks)


@pytest.mark.parametrize("leading", LEADING)
@pytest.mark.parametrize(
    "options",
    [
        {"normalize": False},
        {"normalize": True, "pos_norm": "before_cat"},
        {"normalize": True, "pos_norm": "after_cat"},
        {"normalize": False, "input_dims": (7, 7), "shared": True},
        {"normalize": False, "input_dims": (4, 6, 5)},
    ],
)
def test_block_against_its_block_diagonal_tensor(options, leading):
    options = {"input_dims": (4, 6), "mm_dim": 11, "chunks": 3, "rank": 2, **options}
    fusion = fl.BLOCK(output_dim=3, dtype=torch.float64, **options)
    inputs = inputs_for(options["input_dims"], leading + [leading[-1]] * (len(options["input_dims"]) - 2))
    torch.testing.assert_close(fusion(*inputs), block_reference(fusion, inputs))


def test_block_with_one_chunk_is_mutan():
    block = fl.BLOCK((4, 6), 3, mm_dim=9, chunks=1, rank=4, normalize=False, dtype=torch.float64)
    mutan = fl.MUTAN((4, 6), 3, mm_dim=9, rank=4, dtype=torch.float64)
    with torch.no_grad():
        for i in range(2):
            mutan.projections.linears[i].load_state_dict(block.projections.linears[i].state_dict())
            mutan.merges[i].weight.copy_(block.merges[i].weights[0][0].T)
            mutan.merges[i].bias.copy_(block.merges[i].biases[0][0])
        mutan.linear_out.load_state_dict(block.linear_out.state_dict())
    inputs = inputs_for((4, 6), [(5,), (5,)])
    torch.testing.assert_close(block(*inputs), mutan(*inputs))
    # and the MUTAN / CP form written directly: z = sum_r (A_r x~ + a_r) * (B_r y~ + b_r)
    x_t, y_t = (lin(x) for lin, x in zip(mutan.projections.linears, inputs))
    a = (x_t @ mutan.merges[0].weight.T + mutan.merges[0].bias).reshape(5, 4, 9)
    b = (y_t @ mutan.merges[1].weight.T + mutan.merges[1].bias).reshape(5, 4, 9)
    torch.testing.assert_close(mutan(*inputs), output_layer(mutan, (a * b).sum(1)))


@pytest.mark.parametrize("leading", LEADING)
@pytest.mark.parametrize(
    "options", [{}, {"normalize": True}, {"input_dims": (5, 5, 5)}, {"input_dims": (5, 5), "shared": True}]
)
def test_mutan_against_its_tucker_tensor(options, leading):
    options = {"input_dims": (4, 6), "mm_dim": 8, "rank": 3, **options}
    fusion = fl.MUTAN(output_dim=3, dtype=torch.float64, **options)
    n = len(options["input_dims"])
    inputs = inputs_for(options["input_dims"], leading + [leading[-1]] * (n - 2))
    merges = [fusion.merges[min(i, len(fusion.merges) - 1)] for i in range(n)]
    core = rank_core([linear_rows(m.weight, m.bias) for m in merges], fusion.rank)
    z = apply_tensor(change_modes(core, projection_matrices(fusion, n)), [augment(x) for x in inputs])
    expected = output_layer(fusion, signed_sqrt_l2(z) if fusion.normalize else z)
    torch.testing.assert_close(fusion(*inputs), expected)


def full_core(weight, bias):
    """A bilinear core with bias ``z_o = x^T W_o y + b_o`` as a tensor on augmented inputs."""
    out, i, j = weight.shape
    core = torch.zeros(out, i + 1, j + 1, dtype=weight.dtype)
    core[:, :i, :j] = weight
    core[:, i, j] = bias
    return core


@pytest.mark.parametrize("leading", LEADING)
@pytest.mark.parametrize("options", [{}, {"normalize": True}, {"input_dims": (5, 5), "shared": True}])
def test_tucker_against_its_dense_tensor(options, leading):
    options = {"input_dims": (4, 6), "mm_dim": 5, **options}
    fusion = fl.Tucker(output_dim=3, dtype=torch.float64, **options)
    inputs = inputs_for(options["input_dims"], leading)
    tensor = change_modes(full_core(fusion.core, fusion.core_bias), projection_matrices(fusion, 2))
    z = apply_tensor(tensor, [augment(x) for x in inputs])
    expected = output_layer(fusion, signed_sqrt_l2(z) if fusion.normalize else z)
    torch.testing.assert_close(fusion(*inputs), expected)


@pytest.mark.parametrize("leading", LEADING)
@pytest.mark.parametrize(
    "options", [{"normalize": False}, {"pos_norm": "before_cat"}, {"pos_norm": "after_cat"}]
)
def test_block_tucker_against_its_block_diagonal_tensor(options, leading):
    fusion = fl.BlockTucker((4, 6), 3, mm_dim=10, chunks=3, dtype=torch.float64, **options)
    inputs = inputs_for((4, 6), leading)
    projections = projection_matrices(fusion, 2)
    chunks, offset = [], 0
    for (weight, bias), size in zip(chunk_params(fusion.cores), fusion.chunk_sizes):
        rows = [*range(offset, offset + size), fusion.mm_dim]
        tensor = change_modes(full_core(weight, bias), [p[rows] for p in projections])
        chunks.append(apply_tensor(tensor, [augment(x) for x in inputs]))
        offset += size
    torch.testing.assert_close(fusion(*inputs), normalize_and_output(fusion, chunks))


@pytest.mark.parametrize("leading", LEADING)
@pytest.mark.parametrize("bias", [True, False])
def test_bilinear_is_equation_1(bias, leading):
    fusion = fl.Bilinear((4, 6), 3, bias=bias, dtype=torch.float64)
    x, y = inputs_for((4, 6), leading)
    expected = torch.einsum("oij,...i,...j->...o", fusion.weight, x, y)
    if bias:
        expected = expected + fusion.bias
    torch.testing.assert_close(fusion(x, y), expected)


def test_bilinear_matches_torch_nn_bilinear():
    fusion = fl.Bilinear((4, 6), 3, dtype=torch.float64)
    reference = torch.nn.Bilinear(4, 6, 3, dtype=torch.float64)
    reference.load_state_dict({"weight": fusion.weight, "bias": fusion.bias})
    x, y = inputs_for((4, 6), [(7,), (7,)])
    torch.testing.assert_close(fusion(x, y), reference(x, y))


@pytest.mark.parametrize("leading", LEADING)
@pytest.mark.parametrize("options", [{}, {"input_dims": (4, 6, 5)}])
def test_mlb_without_activation_is_a_rank_mm_dim_tensor(options, leading):
    options = {"input_dims": (4, 6), **options}
    fusion = fl.MLB(output_dim=3, mm_dim=7, activ_input=None, dtype=torch.float64, **options)
    n = len(options["input_dims"])
    inputs = inputs_for(options["input_dims"], leading + [leading[-1]] * (n - 2))
    rows = [linear_rows(lin.weight, lin.bias) for lin in fusion.projections.linears]
    core = rank_core(rows, 1)  # z_m = prod_i (W_i x_i + b_i)_m
    torch.testing.assert_close(
        fusion(*inputs), output_layer(fusion, apply_tensor(core, [augment(x) for x in inputs]))
    )


@pytest.mark.parametrize("leading", LEADING)
def test_mfb_without_activation_is_a_sum_pooled_tensor(leading):
    factor, mm_dim = 3, 5
    fusion = fl.MFB((4, 6), 3, mm_dim=mm_dim, factor=factor, activ_input=None, dtype=torch.float64)
    inputs = inputs_for((4, 6), leading)
    rows = [linear_rows(lin.weight, lin.bias) for lin in fusion.stages[0].linears]
    expanded = rank_core(rows, 1)  # (mm_dim * factor, d0 + 1, d1 + 1), factor the fast index
    core = expanded.reshape(mm_dim, factor, *expanded.shape[1:]).sum(1)
    torch.testing.assert_close(
        fusion(*inputs), output_layer(fusion, apply_tensor(core, [augment(x) for x in inputs]))
    )


def numpy_params(linear):
    return linear.weight.detach().numpy(), linear.bias.detach().numpy()


def test_mfh_against_a_per_sample_loop():
    fusion = fl.MFH((4, 6), 3, mm_dim=5, factor=2, order=3, normalize=True, dtype=torch.float64)
    x, y = inputs_for((4, 6), [(6,), (6,)])
    relu = lambda v: np.maximum(v, 0)  # noqa: E731
    expected = []
    for row in range(6):
        pooled, previous = [], 1.0
        for stage in fusion.stages:
            (w0, b0), (w1, b1) = (numpy_params(lin) for lin in stage.linears)
            previous = previous * relu(w0 @ x[row].numpy() + b0) * relu(w1 @ y[row].numpy() + b1)
            z = np.array([previous[2 * m] + previous[2 * m + 1] for m in range(5)])
            z = np.sign(z) * np.sqrt(np.abs(z))
            pooled.append(z / max(np.linalg.norm(z), 1e-12))
        w, b = numpy_params(fusion.linear_out)
        expected.append(w @ np.concatenate(pooled) + b)
    torch.testing.assert_close(fusion(x, y), torch.tensor(np.array(expected)))


def test_linear_sum_against_a_per_sample_loop():
    fusion = fl.LinearSum((4, 6, 3), 2, mm_dim=5, activ_output="relu", dtype=torch.float64)
    inputs = inputs_for((4, 6, 3), [(4,), (4,), (4,)])
    w, b = numpy_params(fusion.linear_out)
    for row in range(4):
        total = sum(
            np.maximum(lw @ x[row].numpy() + lb, 0)
            for (lw, lb), x in zip(map(numpy_params, fusion.projections.linears), inputs)
        )
        torch.testing.assert_close(
            fusion(*(x[row] for x in inputs)), torch.tensor(np.maximum(w @ total + b, 0))
        )


def brute_force_mcb(fusion, inputs, row):
    m = fusion.mm_dim
    sketches = []
    for x, (hashes, signs) in zip(inputs, fusion.sketches):
        sketch = np.zeros(m)
        for j in range(x.shape[-1]):
            sketch[int(hashes[j])] += float(signs[j]) * float(x[row, j])
        sketches.append(sketch)
    conv = sketches[0]
    for other in sketches[1:]:
        conv = np.array([sum(conv[j] * other[(k - j) % m] for j in range(m)) for k in range(m)])
    w, b = numpy_params(fusion.linear_out)
    return w @ conv + b


@pytest.mark.parametrize("dims", [(4, 6), (4, 6, 3)])
@pytest.mark.parametrize("mm_dim", [16, 15])
def test_mcb_against_a_brute_force_circular_convolution(dims, mm_dim):
    fusion = fl.MCB(dims, 3, mm_dim=mm_dim, dtype=torch.float64)
    inputs = inputs_for(dims, [(3,)] * len(dims))
    out = fusion(*inputs)
    for row in range(3):
        torch.testing.assert_close(out[row], torch.tensor(brute_force_mcb(fusion, inputs, row)))


def test_mcb_sketch_inner_products_estimate_the_outer_product():
    # <psi(x (x) y), psi(x' (x) y')> is an unbiased estimate of <x, x'> <y, y'>: average over sketches.
    x, y = inputs_for((20, 30), [(2,), (2,)], seed=3)
    exact = float((x[0] @ x[1]) * (y[0] @ y[1]))
    estimates = []
    for _ in range(300):
        fusion = fl.MCB((20, 30), 1, mm_dim=64, dtype=torch.float64)
        sketches = [fl.functional.count_sketch(v, h, s, 64) for v, (h, s) in zip((x, y), fusion.sketches)]
        pooled = fl.functional.circular_convolution(sketches)
        estimates.append(float(pooled[0] @ pooled[1]))
    spread = np.std(estimates) / np.sqrt(len(estimates))
    assert abs(np.mean(estimates) - exact) < 4 * spread + 1e-9


@pytest.mark.parametrize("leading", LEADING)
def test_concat_mlp_against_an_explicit_concatenation(leading):
    fusion = fl.ConcatMLP((4, 6), 3, dimensions=(8, 5), activ_hidden="tanh", dtype=torch.float64)
    x, y = inputs_for((4, 6), leading)
    shape = torch.broadcast_shapes(x.shape[:-1], y.shape[:-1])
    hidden = torch.cat([x.expand(*shape, 4), y.expand(*shape, 6)], dim=-1)
    for index, layer in enumerate(fusion.linears):
        hidden = hidden @ layer.weight.T + layer.bias
        if index < len(fusion.linears) - 1:
            hidden = torch.tanh(hidden)
    torch.testing.assert_close(fusion(x, y), hidden)
