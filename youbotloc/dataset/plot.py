"""The trajectory plot of a dataset: labelled positions coloured by time (matplotlib, Agg).

matplotlib is the ``plot`` extra (``pip install 'youbotloc[plot]'``): the Jetson runtime
installs without it. The offline tools check for it before any work: :func:`can_plot` where the
plot is a by-product (``dataset build``, ``evaluate``, ``train``'s curves, the demo: skipped with
a one-line warning), :func:`require_matplotlib` where a plot is asked for by itself.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from youbotloc.extras import optional, require


def require_matplotlib(what: str = "the trajectory plot (--no-plot skips it)") -> ModuleType:
    """matplotlib set to the Agg backend, or :class:`PluginError` naming the ``plot`` extra."""
    require(["matplotlib"], what)
    import matplotlib
    matplotlib.use("Agg", force=False)
    return matplotlib


def can_plot(what: str) -> bool:
    """Whether matplotlib is there for ``what`` (a plot that is not the point of the command);
    without it, one warning line says the plot is skipped and what to install."""
    return optional(["matplotlib"], what)


def plot_trajectory(path: str | Path, t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, *,
                    title: str = "", rejected_xy: tuple[np.ndarray, np.ndarray] | None = None
                    ) -> Path:
    """Write a PNG of the (x, y) labels coloured by time since the first frame."""
    require_matplotlib()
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
