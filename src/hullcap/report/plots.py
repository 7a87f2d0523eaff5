"""Matplotlib helpers of the report: figures drawn on the Agg canvas directly (no pyplot state),
so reports can be written from worker threads.
"""

from __future__ import annotations

from .rundata import RunData


def fig_png(fig) -> bytes:
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def new_figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=100, layout="constrained")


def shade_lost(ax, run: RunData, x) -> None:
    """Red bands over the frames the tracker reported lost."""
    if run.lost is None or len(run.lost) != len(x):
        return
    for f, lost in zip(x, run.lost):
        if lost:
            ax.axvspan(f - 0.5, f + 0.5, color="tab:red", alpha=0.15, lw=0)
