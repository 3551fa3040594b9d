"""Benchmark results: a readable table, and JSON / CSV files that carry the machine they came from."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._warnings import deprecated

COLUMNS = (
    ("fusion", "fusion", "{}"),
    ("sweep_value", "", "{}"),  # titled by the swept hyperparameter's name
    ("batch", "batch", "{}"),
    ("dtype", "dtype", "{}"),
    ("pass", "pass", "{}"),
    ("threads", "thr", "{}"),
    ("parameters", "params", "{:,}"),
    ("gflop", "GFLOP", "{:.4f}"),
    ("median_ms", "median ms", "{:.4f}"),
    ("iqr_ms", "IQR ms", "{:.4f}"),
    ("gflops_per_s", "GFLOP/s", "{:.1f}"),
    ("peak_fraction", "of peak", "{:.0%}"),
    ("peak_mb", "peak MB", "{:.2f}"),
    ("saved_mb", "saved MB", "{:.2f}"),
    ("naive_median_ms", "naive ms", "{:.4f}"),
    ("speedup", "speedup", "{:.2f}x"),
    ("naive_peak_mb", "naive peak MB", "{:.2f}"),
    ("outputs_match", "same output", "{}"),
)


@dataclass
class Report:
    """What one run measured: the machine, its GEMM peaks, one row per case, and what was skipped."""

    machine: dict[str, Any]
    peaks: dict[str, float]
    results: list[dict[str, Any]] = field(default_factory=list)
    """One dict per case, the ``"results"`` of the JSON file."""
    skipped: list[str] = field(default_factory=list)
    run: dict[str, Any] = field(default_factory=dict)
    """The run's own parameters (fusions, preset, batches, ...), so that a JSON file says how it was made."""

    @property
    def rows(self) -> list[dict[str, Any]]:
        """The former name of `results`."""
        deprecated("Report.rows is now called Report.results, as in the JSON file")
        return self.results

    def table(self) -> str:
        columns = [
            column for column in COLUMNS if any(row.get(column[0]) is not None for row in self.results)
        ]
        sweep = next((row["sweep"] for row in self.results if row.get("sweep")), "value")
        cells = [[title if key != "sweep_value" else sweep for key, title, _ in columns]]
        for row in self.results:
            cells.append(
                [fmt.format(row[key]) if row.get(key) is not None else "" for key, _, fmt in columns]
            )
        widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
        lines = ["  ".join(cell.rjust(width) for cell, width in zip(line, widths)) for line in cells]
        lines.insert(1, "  ".join("-" * width for width in widths))
        return "\n".join(lines)

    def header(self) -> str:
        machine = self.machine
        peaks = ", ".join(f"{key}: {value:.0f} GFLOP/s" for key, value in self.peaks.items())
        peaks = peaks or "not measured (--no-peak)"
        isa = " ".join(machine["isa"]) or "no AVX"
        return (
            f"{machine['cpu']} ({machine['logical_cores']} logical cores; {isa}; AMX bf16: "
            f"{'yes' if machine['amx_bf16'] else 'no'}), torch {machine['torch']} "
            f"({machine['torch_cpu_capability']})\nmeasured GEMM peak: {peaks}"
        )

    def to_dict(self) -> dict[str, Any]:
        from .. import __version__

        return {
            "fusionlib": __version__,
            "run": self.run,
            "machine": self.machine,
            "gemm_peak_gflops": self.peaks,
            "results": self.results,
            "skipped": self.skipped,
        }

    def write_json(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    def write_csv(self, path: Path) -> None:
        """One row per case; the machine description is repeated on every row, so rows stand alone."""
        machine = {
            f"machine_{key}": " ".join(value) if isinstance(value, list) else value
            for key, value in self.machine.items()
        }
        keys: list[str] = []
        for row in self.results:
            keys += [key for key in row if key not in keys]
        with open(path, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=[*keys, *machine])
            writer.writeheader()
            for row in self.results:
                cells = {k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in row.items()}
                writer.writerow({**cells, **machine})

    @classmethod
    def read_json(cls, path: Path) -> Report:
        values = json.loads(Path(path).read_text())
        return cls(
            values["machine"],
            values["gemm_peak_gflops"],
            values["results"],
            values.get("skipped", []),
            values.get("run", {}),
        )
