"""The one heatmap of scores between players: a tournament's cross-play and an experiment's head-to-head matrix."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from selfplay.atomic import write_atomic  # noqa: E402

CMAP = "RdBu"  # blue: the row player scores high; red: low; white: even
DPI = 110


def plot_score_matrix(matrix: pd.DataFrame, path: Path, title: str, xlabel: str = "") -> Path:
    """Draw ``matrix`` (row player's mean score against the column player, 0..1; NaN where they never met) with
    each cell's value written in it, to the PNG ``path`` (atomically).

    :param matrix: square, rows and columns the same players.
    :param path: where the PNG goes.
    :param title: the figure's title.
    :param xlabel: the column axis's label (none by default).
    :return: ``path``.
    """
    n = len(matrix)
    fig, ax = plt.subplots(figsize=(2.5 + 0.6 * n, 2 + 0.5 * n))
    image = ax.imshow(matrix.to_numpy(dtype=float), vmin=0, vmax=1, cmap=CMAP)
    for i, j in itertools.product(range(n), repeat=2):
        value = matrix.iat[i, j]
        if np.isfinite(value):
            ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=7)
    ax.set_xticks(range(n), matrix.columns, rotation=60 if n > 4 else 20, ha="right", fontsize=7)
    ax.set_yticks(range(n), matrix.index, fontsize=7)
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=9)
    fig.colorbar(image, ax=ax, fraction=0.046)
    fig.tight_layout()
    write_atomic(Path(path), lambda tmp: fig.savefig(tmp, format="png", dpi=DPI))
    plt.close(fig)
    return Path(path)
