"""Contact sheets of datasets: RGB and every ground-truth layer of a few views (matplotlib)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from npr_mi.images import encode_srgb as _srgb
from npr_mi.utils import atomic_path

COLUMNS = ("rgb", "albedo", "depth", "normal", "roughness", "lines")


def view_panels(image: np.ndarray, gt: dict | None) -> dict[str, np.ndarray]:
    """Displayable (H, W, 3) float images in [0, 1] for one view, keyed by :data:`COLUMNS`.

    Colour layers are sRGB-encoded over a white background; depth is mapped
    with the ``viridis`` colour map over the foreground's range; normals as
    ``(n + 1) / 2``; lines are black (silhouette), red (crease) and blue
    (border) on white.  Without ground truth only ``rgb`` is returned.
    """
    from matplotlib import colormaps

    a = image[..., 3:4]
    panels = {"rgb": _srgb(image[..., :3]) * a + (1 - a)}
    if gt is None:
        return panels
    m = gt["mask"][..., None] > 0.5
    white = np.ones(image.shape[:2] + (3,), dtype=np.float32)
    panels["albedo"] = np.where(m, _srgb(gt["albedo"]), white)
    d = gt["depth"]
    if m.any():
        lo, hi = float(d[m[..., 0]].min()), float(d[m[..., 0]].max())
        dn = np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)
    else:
        dn = np.zeros_like(d)
    panels["depth"] = np.where(m, colormaps["viridis"](1.0 - dn)[..., :3], white)
    panels["normal"] = np.where(m, 0.5 * (gt["normal"] + 1.0), white)
    panels["roughness"] = np.where(m, np.repeat(gt["roughness"][..., None], 3, axis=2), white)
    lines = white.copy()
    for key, colour in (("crease", (0.85, 0.1, 0.1)), ("border", (0.1, 0.2, 0.9)), ("silhouette", (0, 0, 0))):
        if key in gt:
            lines[gt[key]] = colour
    panels["lines"] = lines
    return {k: np.clip(v, 0, 1).astype(np.float32) for k, v in panels.items()}


def dataset_sheet(datasets, path, views_per_split: int = 2, title: str | None = None) -> Path:
    """Write a contact sheet PNG: one row per view, one column per layer of :data:`COLUMNS`.

    Parameters
    ----------
    datasets : Dataset or list of Dataset
        Splits to show (e.g. train and test of one dataset).
    path : str or Path
        Output PNG (written atomically).
    views_per_split : int
        Views taken from each split, evenly spaced (>= 1).
    title : str, optional
        Figure title.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if views_per_split < 1:
        raise ValueError(f"views_per_split: must be >= 1, got {views_per_split}")
    if not isinstance(datasets, (list, tuple)):
        datasets = [datasets]
    rows = []
    for ds in datasets:
        n = len(ds)
        idx = np.unique(np.linspace(0, n - 1, min(views_per_split, n)).round().astype(int))
        for i in idx:
            rows.append((f"{ds.meta.get('split', '')} {i}", view_panels(ds.images[i], ds.gt[i] if ds.gt else None)))
    if not rows:
        raise ValueError("datasets: no views to show")
    fig, axes = plt.subplots(len(rows), len(COLUMNS), figsize=(2.0 * len(COLUMNS), 2.0 * len(rows)),
                             squeeze=False)
    for r, (label, panels) in enumerate(rows):
        for c, name in enumerate(COLUMNS):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if name in panels:
                ax.imshow(panels[name], interpolation="nearest")
            else:
                ax.axis("off")
            if r == 0:
                ax.set_title(name, fontsize=10)
            if c == 0:
                ax.set_ylabel(label, fontsize=9)
    return save_sheet(fig, path, title, fontsize=11)


def save_sheet(fig, path, title: str | None = None, fontsize: int = 10, dpi: int = 100) -> Path:
    """Title, lay out and write a matplotlib figure as a PNG (atomically), then close it."""
    import matplotlib.pyplot as plt

    if title:
        fig.suptitle(title, fontsize=fontsize)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return path
