"""ONNX export of every token module, masks as graph inputs, against onnxruntime."""

from __future__ import annotations

import warnings

import pytest
import torch

import fusionlib as fl

from .conftest import import_extra

N, M = 5, 4


def pair_inputs():
    generator = torch.Generator().manual_seed(0)
    x, y = torch.randn(3, N, 6, generator=generator), torch.randn(3, M, 4, generator=generator)
    return (
        x,
        y,
        torch.arange(N) < torch.tensor([5, 2, 1])[:, None],
        torch.arange(M) < torch.tensor([4, 1, 3])[:, None],
    )


CASES = {
    "BAN": lambda: (fl.BAN(6, 4, glimpses=2, hidden=3, k=2, k_pool=1, readout="sum"), pair_inputs()),
    "CrossAttention": lambda: (fl.CrossAttention(6, 4, dim=4, heads=2, layers=2, positions=True), pair_inputs()),
    "CoAttention": lambda: (fl.CoAttention(6, 4, dim=4, heads=2, layers=1, layernorm="mcan"), pair_inputs()),
    "SelfAttentionPool": lambda: (fl.SelfAttentionPool(6, glimpses=2, hidden=4, output_dim=3), pair_inputs()[::2]),
    "AttentionPool": lambda: (fl.AttentionPool(4, 6, glimpses=2, fusion="mlb", mm_dim=4),
                              (pair_inputs()[1][:, 0], pair_inputs()[0], pair_inputs()[2])),
    "MulT": lambda: (fl.MulT((6, 4), 2, dim=4, heads=2, layers=1), pair_inputs()[:2]),
}  # fmt: skip


@pytest.mark.onnx
@pytest.mark.parametrize("name", sorted(CASES))
def test_onnx_export_with_masks_matches_onnxruntime(name, tmp_path):
    onnxruntime = import_extra("onnxruntime", "onnx")
    import_extra("onnxscript", "onnx")
    torch.manual_seed(0)
    module, args = CASES[name]()
    module = module.eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(module, tuple(args), dynamo=True, verbose=False)
    path = tmp_path / f"{name}.onnx"
    program.save(str(path))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {arg.name: value.numpy() for arg, value in zip(session.get_inputs(), args)}
    outputs = session.run(None, feeds)
    with torch.no_grad():
        expected = module(*args)
    expected = expected if isinstance(expected, tuple) else (expected,)
    for got, want in zip(outputs, expected):
        # onnxruntime's kernels: another float32 rounding of the same formula, a few layers deep.
        torch.testing.assert_close(torch.from_numpy(got), want, rtol=1e-4, atol=1e-5)
