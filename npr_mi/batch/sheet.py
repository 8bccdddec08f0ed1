"""The contact sheet of a batch: one labelled picture per render set, in rows (matplotlib)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.sheet import save_sheet


def read_picture(path) -> np.ndarray:
    """A PNG as display values: (H, W, 3) float32 in [0, 1] (no transfer curve applied)."""
    import imageio.v3 as iio

    img = np.asarray(iio.imread(path))
    if img.ndim == 2:
        img = img[..., None]
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    img = img.astype(np.float32) / scale
    if img.shape[-1] == 4:
        a = img[..., 3:4]
        img = img[..., :3] * a + (1.0 - a)
    elif img.shape[-1] != 3:
        img = np.repeat(img[..., :1], 3, axis=-1)
    return np.clip(img, 0.0, 1.0)


def contact_sheet(rows, path, title: str | None = None, cell_in: float = 1.8) -> Path:
    """Write a PNG grid of pictures with a label over each and a label at the left of each row.

    Parameters
    ----------
    rows : list of (str, list of (str, path or None[, str]))
        Row label and its cells: a cell's label and its PNG, or None for a
        unit without a picture, drawn as a grey panel with the cell's third
        element as its text (default ``failed``).
    path : path
        The sheet (written atomically).
    title : str, optional
        Figure title.
    cell_in : float
        Size of one cell in inches (100 dpi).

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = [(label, list(cells)) for label, cells in rows]
    if not rows or not any(cells for _, cells in rows):
        raise ValueError("rows: nothing to show")
    ncol = max(len(cells) for _, cells in rows)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(cell_in * ncol + 0.6, cell_in * len(rows) + 0.6),
                             squeeze=False)
    for r, (row_label, cells) in enumerate(rows):
        for c in range(ncol):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(cells):
                ax.axis("off")
                continue
            label, png, *note = cells[c]
            if png is not None:
                ax.imshow(read_picture(png), interpolation="nearest")
            else:
                ax.imshow(np.full((8, 8, 3), 0.85, np.float32))
                ax.text(0.5, 0.5, note[0] if note and note[0] else "failed", color=(0.75, 0.05, 0.05),
                        ha="center", va="center", transform=ax.transAxes, fontsize=10)
            ax.set_title(label, fontsize=7)
            if c == 0:
                ax.set_ylabel(row_label, fontsize=8)
    return save_sheet(fig, path, title)
