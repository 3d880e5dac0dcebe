"""What every report figure shares: matplotlib without a display, the project's font sizes, a title
that wraps to the figure's width."""

from __future__ import annotations

import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402,F401 - re-exported for the figure modules

plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8})


def suptitle(fig, text: str, fontsize: float = 11) -> None:
    """A figure title wrapped to the figure's width (a one-task figure is narrower than its title)."""
    chars = max(20, int(fig.get_figwidth() * 72 / (0.55 * fontsize)))
    fig.suptitle(textwrap.fill(text, chars), fontsize=fontsize)
