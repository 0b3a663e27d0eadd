"""The trajectory plot of a dataset: labelled positions coloured by time (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_trajectory(path: str | Path, t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, *,
                    title: str = "", rejected_xy: tuple[np.ndarray, np.ndarray] | None = None
                    ) -> Path:
    """Write a PNG of the (x, y) labels coloured by time since the first frame."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    if t_ns.size:
        rel = (t_ns - t_ns.min()) / 60e9
        sc = ax.scatter(x, y, c=rel, s=2, cmap="viridis", linewidths=0)
        fig.colorbar(sc, ax=ax, label="time (min)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or f"{t_ns.size} labelled frames")
    out = Path(path)
    fig.savefig(out, format="png")
    return out
