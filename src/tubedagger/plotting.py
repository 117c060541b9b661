"""The one matplotlib set-up of the package: headless (Agg), imported only when a figure is drawn."""

from __future__ import annotations


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed; figures are written to files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
