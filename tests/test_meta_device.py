"""Every fusion and token module built and called on the ``meta`` device, forward and backward, with its
options: no tensor is made on the CPU behind the caller's device (an ``arange``, a mask, a fill value, a
cached table), and no check reads values a meta tensor does not hold."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import fusionlib as fl
from fusionlib.tokens import TokenModule

from .configs import SMALL


class _CpuTensors(TorchDispatchMode):
    """Records every op that returns a tensor on the CPU."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for value in out if isinstance(out, (tuple, list)) else (out,):
            if isinstance(value, torch.Tensor) and value.device.type == "cpu":
                self.ops.append(str(func))
        return out


def _tensors(value: Any) -> list[torch.Tensor]:
    if isinstance(value, torch.Tensor):
        return [value]
    if isinstance(value, (tuple, list)):
        return [t for item in value for t in _tensors(item)]
    if isinstance(value, dict):
        return [t for item in value.values() for t in _tensors(item)]
    return []


def _run_on_meta(build: Callable[[], torch.nn.Module], call: Callable[[torch.nn.Module], Any]) -> None:
    watch = _CpuTensors()
    with watch:
        module = build()
        assert all(p.is_meta for p in module.parameters())
        outputs = _tensors(call(module))
        assert outputs
        assert all(t.is_meta for t in outputs), [t.device for t in outputs]
        sum(t.float().sum() for t in outputs if t.requires_grad).backward()
    assert not watch.ops, sorted(set(watch.ops))


def _meta(*shape: int) -> torch.Tensor:
    return torch.randn(*shape, device="meta", requires_grad=True)


def _fusion_cases() -> dict[str, tuple[Callable[[], torch.nn.Module], Callable[[torch.nn.Module], Any]]]:
    cases = {}
    for name in fl.list_fusions():
        options = dict(SMALL[name])
        dims, out = options.pop("input_dims"), options.pop("output_dim")

        def plain(name=name, dims=dims, out=out, options=options):
            return fl.create(name, dims, out, device="meta", **options)

        def absent(name=name, dims=dims, out=out, options=options):
            built = fl.create(
                name, dims, out, device="meta", missing_inputs=True, modality_dropout=0.3, **options
            )
            return built.train()

        def present(module, dims=dims):
            mask = torch.ones(3, len(dims), dtype=torch.bool, device="meta")
            return module(*(_meta(3, d) for d in dims), present=mask)

        def one_absent(module, dims=dims):
            return module(None, *(_meta(3, d) for d in dims[1:]))

        cases[name] = (plain, lambda module, dims=dims: module(*(_meta(3, d) for d in dims)))
        cases[f"{name} with present= in training"] = (absent, present)
        cases[f"{name} with an absent input"] = (absent, one_absent)
    return cases


def _mask(*shape: int) -> torch.Tensor:
    return torch.ones(*shape, dtype=torch.bool, device="meta")


def _lengths(batch: int, count: int) -> torch.Tensor:
    return torch.full((batch,), count, dtype=torch.long, device="meta")


# Each token module with the options that take another path: token dropout in training, maps, causal
# masks, positions, lengths, the readouts.
TOKEN_CASES: dict[str, tuple[Callable[..., torch.nn.Module], Callable[[torch.nn.Module], Any]]] = {
    "BilinearAttention": (
        lambda **d: fl.BilinearAttention(3, 4, glimpses=2, hidden=2, k=2, token_dropout=0.2, **d).train(),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), _mask(2, 5), _mask(2, 6)),
    ),
    "BAN": (
        lambda **d: fl.BAN(3, 4, glimpses=2, hidden=2, k=2, k_pool=2, token_dropout=0.2, **d).train(),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), _mask(2, 5), _mask(2, 6), return_attention=True),
    ),
    "BAN shared": (
        lambda **d: fl.BAN(3, 4, glimpses=2, hidden=2, k=2, shared=True, batch_norm=True, softmax="none", **d).train(),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), y_lengths=_lengths(2, 4)),
    ),
    "CrossAttention": (
        lambda **d: fl.CrossAttention(3, 4, dim=4, heads=2, layers=2, positions=True, causal=True,
                                      scale_embeddings=True, token_dropout=0.2, **d).train(),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), _mask(2, 5), _mask(2, 6), return_attention=True),
    ),
    "CrossAttention over itself": (
        lambda **d: fl.CrossAttention(3, 3, dim=4, heads=2, layers=2, positions=True, **d),
        lambda m: m(_meta(2, 5, 3), None, x_lengths=_lengths(2, 4)),
    ),
    "CoAttention": (
        lambda **d: fl.CoAttention(3, 4, dim=4, heads=2, layers=2, token_dropout=0.2, **d).train(),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), _mask(2, 5), _mask(2, 6), return_attention=True),
    ),
    "CoAttention encoder-decoder": (
        lambda **d: fl.CoAttention(3, 4, dim=4, heads=2, layers=2, mode="encoder_decoder", layernorm="mcan", **d),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), x_lengths=_lengths(2, 3)),
    ),
    "SelfAttentionPool": (
        lambda **d: fl.SelfAttentionPool(3, glimpses=2, hidden=4, output_dim=5, token_dropout=0.2, **d).train(),
        lambda m: (m(_meta(2, 5, 3), _mask(2, 5)), m.attention(_meta(2, 5, 3), lengths=_lengths(2, 3))),
    ),
    "AttentionPool": (
        lambda **d: fl.AttentionPool(3, 4, glimpses=2, fusion="mlb", mm_dim=6, token_dropout=0.2, **d).train(),
        lambda m: (m(_meta(2, 3), _meta(2, 6, 4), _mask(2, 6)), m.attention(_meta(2, 3), _meta(2, 6, 4))),
    ),
    "MulT": (
        lambda **d: fl.MulT((3, 4, 2), 2, dim=4, heads=2, layers=1, token_dropout=0.2, input_dropout=0.1,
                            causal=True, **d).train(),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), _meta(2, 7, 2), masks=[_mask(2, 5), None, _mask(7)],
                    lengths=[None, _lengths(2, 3), None], return_attention=True),
    ),
    "MulT mean readout": (
        lambda **d: fl.MulT((3, 4), 2, dim=4, heads=2, layers=1, readout="mean", **d),
        lambda m: m(_meta(2, 5, 3), _meta(2, 6, 4), masks=[_mask(2, 5), None]),
    ),
}  # fmt: skip


def test_every_token_module_has_a_meta_case():
    built = {type(build(device="meta")).__name__ for build, _ in TOKEN_CASES.values()}
    assert built == set(TokenModule.classes)


@pytest.mark.parametrize("name", sorted(_fusion_cases()))
def test_a_fusion_runs_on_meta(name):
    build, call = _fusion_cases()[name]
    _run_on_meta(build, call)


@pytest.mark.parametrize("name", sorted(TOKEN_CASES))
def test_a_token_module_runs_on_meta(name):
    build, call = TOKEN_CASES[name]
    _run_on_meta(lambda: build(device="meta"), call)


@pytest.mark.parametrize("name", sorted(TOKEN_CASES))
def test_a_token_module_runs_under_a_meta_default_device(name):
    build, call = TOKEN_CASES[name]
    with torch.device("meta"):
        _run_on_meta(build, call)


@pytest.mark.parametrize("name", fl.list_fusions())
def test_a_fusion_runs_under_a_meta_default_device(name):
    options = dict(SMALL[name])
    dims, out = options.pop("input_dims"), options.pop("output_dim")
    with torch.device("meta"):
        _run_on_meta(lambda: fl.create(name, dims, out, **options), lambda m: m(*(_meta(3, d) for d in dims)))
