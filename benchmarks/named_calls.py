"""The cost of a call by name against the positional call, same fusion, same inputs, side by side.

python benchmarks/named_calls.py --fusions mlb block --batch 1
"""

from __future__ import annotations

import argparse

import torch
from torch.utils import benchmark

import fusionlib as fl
from fusionlib.bench.presets import PRESETS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fusions", nargs="+", default=["mlb", "block", "mutan"])
    parser.add_argument("--preset", default="beef", choices=sorted(PRESETS))
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--min-run-time", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    preset = PRESETS[args.preset]
    print(f"{args.preset} sizes, batch {args.batch}, forward in inference mode, 1 thread: median (IQR) us")
    print("| fusion | positional | mapping | keywords | mapping - positional |")
    print("|---|---|---|---|---|")
    for name in args.fusions:
        cls = fl.get_fusion_class(name)
        settings = cls.benchmark_settings.get(args.preset, {})
        dims = dict(zip(("trajectory", "layer3"), preset.input_dims))
        fusion = fl.create(name, dims, preset.output_dim_for(name), **settings).eval()
        inputs = [torch.randn(args.batch, d) for d in dims.values()]
        given = dict(zip(dims, inputs))
        statements = {
            "positional": "fusion(*inputs)",
            "mapping": "fusion(given)",
            "keywords": "fusion(**given)",
        }
        scope = {"fusion": fusion, "inputs": inputs, "given": given}
        times = {}
        with torch.inference_mode():
            for label, statement in statements.items():
                measured = benchmark.Timer(statement, globals=scope).blocked_autorange(
                    min_run_time=args.min_run_time
                )
                times[label] = (measured.median * 1e6, measured.iqr * 1e6)
        cells = [f"{median:.1f} ({iqr:.1f})" for median, iqr in times.values()]
        print(f"| {name} | {' | '.join(cells)} | {times['mapping'][0] - times['positional'][0]:+.1f} |")


if __name__ == "__main__":
    main()
