"""Block at the BEEF sizes, batch 16, forward: the reference, fusionlib eager and fusionlib under torch.compile.

python benchmarks/compiled_block.py      # about 30 seconds
"""

import time

import torch
from torch.utils.benchmark import Timer

import fusionlib as fl
from fusionlib.bench.reference import reference_for

torch.set_num_threads(1)
torch.manual_seed(0)
f = fl.Block((26, 256), 7, mm_dim=256, chunks=5, rank=5, pos_norm="after_cat").eval()
r = reference_for(f).eval()
x, y = torch.randn(16, 26), torch.randn(16, 256)
t0 = time.perf_counter()
c = torch.compile(f)
with torch.inference_mode():
    c(x, y)
print(f"compile {time.perf_counter() - t0:.0f} s")
with torch.inference_mode():
    torch.testing.assert_close(c(x, y), f(x, y), rtol=1e-4, atol=1e-5)
    for _ in range(3):
        row = []
        for name, m in (("reference", r), ("fusionlib eager", f), ("fusionlib compiled", c)):
            row.append(
                (
                    name,
                    Timer("m(x, y)", globals={"m": m, "x": x, "y": y}, num_threads=1)
                    .blocked_autorange(min_run_time=0.3)
                    .median
                    * 1e3,
                )
            )
        print(
            "  ".join(f"{n} {t:.3f} ms" for n, t in row),
            f"compiled vs reference {row[0][1] / row[2][1]:.2f}x",
        )
