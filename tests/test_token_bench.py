"""The peers' formulations compute what the token modules compute; fusionlib-bench tokens runs and writes."""

from __future__ import annotations

import json

import pytest
import torch

import fusionlib as fl
from fusionlib.bench.cli import main
from fusionlib.tokens.plain import plain_formulation

B, N, M = 3, 6, 5


def sets():
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(B, N, 10, dtype=torch.float64, generator=generator)
    y = torch.randn(B, M, 7, dtype=torch.float64, generator=generator)
    # Every row keeps a real token: the peers' formulations are NaN or average the padding on empty rows.
    x_mask = torch.arange(N) < torch.tensor([6, 3, 1])[:, None]
    y_mask = torch.arange(M) < torch.tensor([5, 2, 4])[:, None]
    return x, y, x_mask, y_mask


MODULES = {
    "bilinear": lambda: fl.BilinearAttention(10, 7, 3, 4, 2),
    "ban": lambda: fl.BAN(10, 7, 3, 4, 2, 2, readout="sum"),
    "cross": lambda: fl.CrossAttention(10, 7, dim=8, heads=2, layers=2, dropout=0.0),
    "co": lambda: fl.CoAttention(10, 7, dim=8, heads=2, layers=2, dropout=0.0),
}


@pytest.mark.parametrize(
    ("name", "options"), [*((name, {}) for name in sorted(MODULES)), ("bilinear", {"broadcast": True})]
)
def test_peer_formulations_agree_with_the_modules(name, options):
    torch.manual_seed(0)
    module = MODULES[name]().double().eval()
    plain = plain_formulation(module, **options)
    x, y, x_mask, y_mask = sets()
    ours, theirs = module(x, y, x_mask, y_mask), plain(x, y, x_mask, y_mask)
    for a, b in zip(
        ours if isinstance(ours, tuple) else (ours,), theirs if isinstance(theirs, tuple) else (theirs,)
    ):
        keep = x_mask[..., None].expand_as(a) if name == "cross" else torch.ones_like(a, dtype=torch.bool)
        torch.testing.assert_close(a[keep], b[keep])


def test_peer_self_attention_pool_and_mult_agree():
    torch.manual_seed(0)
    x, _, x_mask, _ = sets()
    pool = fl.SelfAttentionPool(10, 2, 4, 3, dropout=0.0).double()
    torch.testing.assert_close(pool(x, x_mask), plain_formulation(pool)(x, x_mask))
    mult = fl.MulT((10, 7, 5), 2, dim=4, heads=2, layers=1, dropout=0, embed_dropout=0, attention_dropout=0,
                   memory_attention_dropout=0).double().eval()  # fmt: skip
    streams = [torch.randn(B, t, d, dtype=torch.float64) for t, d in ((6, 10), (5, 7), (4, 5))]
    torch.testing.assert_close(mult(*streams), plain_formulation(mult)(*streams))


def test_the_tokens_command_measures_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "tokens.json"
    arguments = ["tokens", "self_attention_pool", "--batch", "2", "--pass", "forward", "--min-run-time", "0.01",
                 "--json", str(out)]  # fmt: skip
    assert main(arguments) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["module"], r["preset"], r["batch"]) for r in rows] == [
        ("self_attention_pool", "mcan_small", 2)
    ]
    assert rows[0]["median_ms"] > 0
    assert rows[0]["parameters"] == 788_481
    assert "| self_attention_pool | mcan_small | 2 | forward |" in capsys.readouterr().out
    assert main(arguments) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["tokens", "bann"]) == 2


def test_rounds_are_counted_and_must_be_odd(capsys, monkeypatch):
    from fusionlib.bench import tokens as token_bench

    calls = []
    real = token_bench.timed

    def counting(step, threads, seconds):
        calls.append(seconds)
        return real(step, threads, seconds)

    monkeypatch.setattr(token_bench, "timed", counting)
    arguments = [
        "tokens",
        "self_attention_pool",
        "--batch",
        "2",
        "--pass",
        "forward",
        "--min-run-time",
        "0.05",
    ]
    assert main([*arguments, "--rounds", "5"]) == 0
    assert len(calls) == 10
    assert all(abs(seconds - 0.01) < 1e-12 for seconds in calls)
    assert main([*arguments, "--rounds", "4"]) == 2
    assert "argument --rounds: must be odd (the median round is reported), got '4'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--batch", "-1"], "argument --batch: must be a whole number of at least 1, got '-1'"),
        (["--batch", "0"], "argument --batch: must be a whole number of at least 1, got '0'"),
        (["--batch", "two"], "argument --batch: expected a whole number, got 'two'"),
        (["--threads", "0"], "argument --threads: must be a whole number of at least 1, got '0'"),
        (["--min-run-time", "nan"], "argument --min-run-time: must be a finite number of seconds above 0"),
        (["--min-run-time", "inf"], "argument --min-run-time: must be a finite number of seconds above 0"),
        (["--min-run-time", "0"], "argument --min-run-time: must be a finite number of seconds above 0"),
        (["--rounds", "-3"], "argument --rounds: must be a whole number of at least 1, got '-3'"),
    ],
)
def test_the_tokens_commands_numbers_are_checked_before_anything_runs(capsys, option, message):
    assert main(["tokens", "self_attention_pool", *option]) == 2
    error = capsys.readouterr().err
    assert message in error, error
    assert "Traceback" not in error


def test_a_batch_too_large_for_memory_is_refused_before_allocating(capsys):
    import tracemalloc

    tracemalloc.start()
    try:
        assert main(["tokens", "self_attention_pool", "--batch", "1000000000"]) == 2
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    error = capsys.readouterr().err
    assert "error: self_attention_pool at batch 1000000000 (mcan_small): its inputs alone need" in error
    assert "TiB" in error
    assert "choose a smaller batch" in error
    assert peak < 64 << 20


def test_the_fusion_benchmark_refuses_a_batch_too_large_for_memory(capsys):
    assert main(["mlb", "--preset", "beef", "--batch", "1000000000", "--no-peak", "--no-progress"]) == 2
    assert "error: mlb at batch 1000000000: its inputs alone need 1.0 TiB" in capsys.readouterr().err
