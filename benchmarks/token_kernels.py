"""The two kernels the token modules' benchmark section cites, timed alone, side by side (1 thread):

- BilinearAttention's logits (`fusionlib.tokens.bilinear_attention.bilinear_logits`, one product for
  every glimpse) against BAN's ``einsum("gc,bnc,bmc->bgnm")``, at 100 regions x 14 words, ``k·hidden``
  3072, 8 glimpses, batch 16, inference;
- multi-head attention through ``scaled_dot_product_attention`` against the explicit
  ``softmax(masked_fill(QKᵀ/√e)) V``, forward and backward, at MCAN-small's guided attention (8 heads of
  64, 100 queries over 14 keys, batch 64) and at MulT's (5 heads, 500 over 500 steps, batch 1).

``--sweep`` times the two attentions over key counts and (sample, head) pairs, forward and forward +
backward, at the threads given: the measurement behind `fusionlib.tokens._attention.use_scores`.

    python benchmarks/token_kernels.py
    python benchmarks/token_kernels.py --sweep --threads 1 2
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch.utils.benchmark import Timer

from fusionlib.tokens.bilinear_attention import bilinear_logits


def median_ms(fn, seconds: float = 1.0) -> float:
    threads = torch.get_num_threads()
    return (
        Timer("fn()", globals={"fn": fn}, num_threads=threads).blocked_autorange(min_run_time=seconds).median
        * 1e3
    )


def logits() -> None:
    batch, regions, words, width, glimpses = 16, 100, 14, 3072, 8
    generator = torch.Generator().manual_seed(0)
    x, y = (
        torch.randn(batch, regions, width, generator=generator),
        torch.randn(batch, words, width, generator=generator),
    )
    weight, bias = (
        torch.randn(glimpses, width, generator=generator),
        torch.randn(glimpses, generator=generator),
    )
    with torch.inference_mode():
        ours = median_ms(lambda: bilinear_logits(x, y, weight, bias))
        peer = median_ms(lambda: torch.einsum("gc,bnc,bmc->bgnm", weight, x, y) + bias[None, :, None, None])
    print(f"logits, batch {batch}, {regions} x {words}: bilinear_logits {ours:.1f} ms, einsum {peer:.1f} ms, "
          f"{peer / ours:.2f}x")  # fmt: skip


def attention_inputs(batch: int, heads: int, queries: int, keys: int, width: int):
    generator = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(batch, heads, n, width, generator=generator).requires_grad_()
               for n in (queries, keys, keys))  # fmt: skip
    allowed = (torch.arange(keys) < keys - 3)[None, None, None, :]
    grad = torch.randn(batch, heads, queries, width, generator=generator)

    def sdpa() -> torch.Tensor:
        return F.scaled_dot_product_attention(q, k, v, attn_mask=allowed)

    def explicit() -> torch.Tensor:
        scores = (q @ k.transpose(-1, -2) / width**0.5).masked_fill(~allowed, -1e9)
        return torch.softmax(scores, -1) @ v

    def step(fn):
        def run() -> None:
            q.grad = k.grad = v.grad = None
            fn().backward(grad)

        return run

    return sdpa, explicit, step


def attention(batch: int, heads: int, queries: int, keys: int, width: int) -> None:
    sdpa, explicit, step = attention_inputs(batch, heads, queries, keys, width)
    times = [median_ms(step(fn)) for fn in (sdpa, explicit)]
    print(f"attention fwd+bwd, batch {batch}, {heads} heads of {width}, {queries} over {keys}: "
          f"sdpa {times[0]:.1f} ms, explicit {times[1]:.1f} ms, sdpa/explicit {times[1] / times[0]:.2f}x")  # fmt: skip


def sweep(threads: list[int]) -> None:
    """explicit / SDPA time (below 1: the scores written out are faster) over keys and problem counts."""
    shapes = [(64, 8, 64), (8, 8, 64), (1, 8, 64), (16, 5, 6)]  # MCAN-small at 64, 8, 1; MulT's heads
    pairs = [(14, 14), (100, 14), (36, 14), (100, 24), (14, 36), (100, 100)]
    print(
        "| threads | batch x heads, width | queries x keys | forward explicit/sdpa | fwd+bwd explicit/sdpa |"
    )
    print("|---|---|---|---|---|")
    for count in threads:
        torch.set_num_threads(count)
        for batch, heads, width in shapes:
            for queries, keys in pairs:
                sdpa, explicit, step = attention_inputs(batch, heads, queries, keys, width)
                with torch.no_grad():
                    forward = median_ms(explicit, 0.4) / median_ms(sdpa, 0.4)
                training = median_ms(step(explicit), 0.4) / median_ms(step(sdpa), 0.4)
                print(f"| {count} | {batch} x {heads}, {width} | {queries} x {keys} | {forward:.2f} | "
                      f"{training:.2f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sweep", action="store_true", help="the SDPA / written-out crossover table")
    parser.add_argument("--threads", type=int, nargs="+", default=[1])
    arguments = parser.parse_args()
    if arguments.sweep:
        sweep(arguments.threads)
        raise SystemExit
    torch.set_num_threads(1)
    logits()
    attention(64, 8, 100, 14, 64)
    attention(1, 5, 500, 500, 12)
