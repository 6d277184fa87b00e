"""What the first cell of every notebook sets up (the notebooks run with this folder as cwd).

Importing it selects matplotlib's Agg backend (no display server needed), runs torch on one
intra-op thread (on a small shared CPU, thread hand-offs cost more than they save here: several
times slower with 2 threads on a loaded 2-core machine; remove it on a big machine), widens
pandas' tables, and starts the notebook's clock.
"""

from __future__ import annotations

import io
import time

import matplotlib

matplotlib.use("Agg")
import pandas as pd  # noqa: E402 (after the backend is chosen)
import torch  # noqa: E402
from IPython.display import Image, display  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

__all__ = ["Figure", "ran_for", "show"]

torch.set_num_threads(1)
pd.set_option("display.width", 140)
pd.set_option("display.max_columns", 20)
_START = time.perf_counter()


def show(fig: Figure) -> None:
    """Render ``fig`` as a PNG output cell (Agg canvas; no display server needed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    display(Image(buf.getvalue()))


def ran_for() -> str:
    """``"notebook ran in S s"``, seconds since the setup cell."""
    return f"notebook ran in {time.perf_counter() - _START:.1f} s"
