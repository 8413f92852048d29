"""Per-step run records: a CSV written (and flushed) as the run goes, and the costs/lambda plot.

The in-process runner and the ROS launcher write the same columns, so one plot serves both:
step, time_s, cost_<m> (normalised J_m / J_ref), max_cost, lambda_<m>, x_<i>, y_<i> (metres).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np


class RunLog:
    def __init__(self, path: str | Path, num_fields: int, num_robots: int, dt_s: float, meta: dict | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.dt_s = dt_s
        self._file = open(self.path, "w", newline="")
        self._csv = csv.writer(self._file)
        self._csv.writerow(["step", "time_s"] + [f"cost_{m}" for m in range(num_fields)] + ["max_cost"]
                           + [f"lambda_{m}" for m in range(num_fields)]
                           + [c for i in range(num_robots) for c in (f"x_{i}", f"y_{i}")])
        self._file.flush()
        if meta is not None:
            self.path.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=str))

    def write(self, step: int, costs, lam, positions_m) -> None:
        costs = np.asarray(costs, float)
        self._csv.writerow([step, f"{step * self.dt_s:g}"] + [f"{c:.9g}" for c in costs] + [f"{costs.max():.9g}"]
                           + [f"{v:.9g}" for v in np.asarray(lam, float)]
                           + [f"{v:.6f}" for v in np.asarray(positions_m, float).ravel()])
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_run(path: str | Path) -> dict:
    """Columns of a run CSV as float arrays (an interrupted run reads up to its last full row)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    data = np.array(body, dtype=float).reshape(len(body), len(header))
    return {name: data[:, k] for k, name in enumerate(header)}


def plot_run(csv_path: str | Path, png_path: str | Path | None = None, title: str = "") -> Path:
    """Per-field costs and lambda over time (as in the paper's case-study figure)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    run = read_run(csv_path)
    fields = sorted(int(k.split("_")[1]) for k in run if k.startswith("cost_"))
    png_path = Path(png_path) if png_path else Path(csv_path).with_suffix(".png")
    fig, (ax_c, ax_l) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for m in fields:
        line, = ax_c.plot(run["time_s"], run[f"cost_{m}"], label=f"field {m}")
        ax_l.plot(run["time_s"], run[f"lambda_{m}"], color=line.get_color(), drawstyle="steps-post")
    ax_c.plot(run["time_s"], run["max_cost"], "k--", lw=1, label="max")
    ax_c.set_ylabel("normalised cost J_m / J_ref")
    ax_l.set_ylabel("dual weight lambda_m")
    ax_l.set_xlabel("time [s]")
    for ax in (ax_c, ax_l):
        ax.grid(True, alpha=0.3)
    ax_c.legend(ncol=3, fontsize=8)
    if title:
        ax_c.set_title(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return png_path
