"""``python -m examples.vqa``: the four models on the synthetic VQA task, 3 seeds, a table and a picture.

Writes ``results.json``, ``table.md`` and ``attention.png`` into ``--out`` (a new folder: an earlier
run's results are never replaced).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from .data import COLOURS, make_split
from .models import MODELS, VQAModel
from .pictures import draw_attention
from .train import evaluate, fit


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m examples.vqa", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--train", type=int, default=4000, help="training questions")
    parser.add_argument("--test", type=int, default=1000, help="test questions")
    parser.add_argument("--out", type=Path, default=Path("runs/vqa"))
    args = parser.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        print(f"error: --out {args.out} holds another run's results; choose another folder", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(min(2, torch.get_num_threads()))
    test = make_split(args.test, seed=10_000)
    results: dict[str, list[dict[str, float | None]]] = {name: [] for name in MODELS}
    last_models: dict[str, VQAModel] = {}
    started = time.perf_counter()
    for seed in args.seeds:
        train = make_split(args.train, seed=seed)
        for name, build in MODELS.items():
            torch.manual_seed(seed)
            model = build()
            fit(model, train, epochs=args.epochs, seed=seed)
            results[name].append(evaluate(model, test))
            last_models[name] = model
            print(f"seed {seed}  {name:<32} accuracy {results[name][-1]['accuracy']:.3f}", flush=True)
    elapsed = time.perf_counter() - started
    table = table_of(results, args.seeds, elapsed)
    print(table)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "results.json").write_text(json.dumps({"seeds": args.seeds, "epochs": args.epochs,
                                                       "seconds": elapsed, "results": results}, indent=2) + "\n")  # fmt: skip
    draw_attention(last_models, test, args.out / "attention.png")
    print(f"wrote {args.out / 'table.md'}, {args.out / 'results.json'}, {args.out / 'attention.png'}")
    return 0


def _spread(values: list[float]) -> str:
    return (
        f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"
        if len(values) > 1
        else f"{values[0]:.3f}"
    )


def table_of(results: dict[str, list[dict[str, float | None]]], seeds: list[int], seconds: float) -> str:
    lines = [f"Test accuracy over seeds {seeds} (mean ± std; chance {1 / COLOURS:.3f}), and the mean attention "
             f"weight on the region the question asks about; {seconds:.0f} s in all.", "",
             "| model | test accuracy | attention on the asked-about region |", "|---|---|---|"]  # fmt: skip
    for name, runs in results.items():
        masses = [run["target_mass"] for run in runs if run["target_mass"] is not None]
        mass = _spread(masses) if masses else "(no attention)"
        lines.append(f"| {name} | {_spread([run['accuracy'] for run in runs])} | {mass} |")  # type: ignore[misc]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
