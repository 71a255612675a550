"""The figures: a run's trajectory (:mod:`.trajectory`) and animation (:mod:`.animation`),
eps-cegis's removed boxes (:mod:`.boxes`), a decision tree (:mod:`.tree`), the game graph D
(:mod:`.games`) and a sweep's outcome and latency (:mod:`.sweep`). In each module the data
of a figure is computed by functions of their own, apart from the drawing; matplotlib is
imported only to draw, with the Agg backend (no display needed)."""


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, out_png, dpi: int):
    """Write ``fig`` to ``out_png`` (its parent directories created) and close it, also when
    writing fails; returns the path."""
    from pathlib import Path

    try:
        out = Path(out_png)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    finally:
        pyplot().close(fig)
    return out
