"""The two kernels the token modules' benchmark section cites, timed alone, side by side (1 thread):

- BilinearAttention's logits (`fusionlib.tokens.bilinear_attention.bilinear_logits`, one product for
  every glimpse) against BAN's ``einsum("gc,bnc,bmc->bgnm")``, at 100 regions x 14 words, ``k·hidden``
  3072, 8 glimpses, batch 16, inference;
- multi-head attention through ``scaled_dot_product_attention`` against the explicit
  ``softmax(masked_fill(QKᵀ/√e)) V``, forward and backward, at MCAN-small's guided attention (8 heads of
  64, 100 queries over 14 keys, batch 64) and at MulT's (5 heads, 500 over 500 steps, batch 1).

    python benchmarks/token_kernels.py
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.utils.benchmark import Timer

from fusionlib.tokens.bilinear_attention import bilinear_logits


def median_ms(fn, seconds: float = 1.0) -> float:
    return (
        Timer("fn()", globals={"fn": fn}, num_threads=1).blocked_autorange(min_run_time=seconds).median * 1e3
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


def attention(batch: int, heads: int, queries: int, keys: int, width: int) -> None:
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

    times = []
    for fn in (sdpa, explicit):

        def step(fn=fn) -> None:
            q.grad = k.grad = v.grad = None
            fn().backward(grad)

        times.append(median_ms(step))
    print(f"attention fwd+bwd, batch {batch}, {heads} heads of {width}, {queries} over {keys}: "
          f"sdpa {times[0]:.1f} ms, explicit {times[1]:.1f} ms, sdpa/explicit {times[1] / times[0]:.2f}x")  # fmt: skip


if __name__ == "__main__":
    torch.set_num_threads(1)
    logits()
    attention(64, 8, 100, 14, 64)
    attention(1, 5, 500, 500, 12)
