"""What the benchmarks share: a printed table that is also kept as markdown next to its JSON, and
grouped bar-chart panels per scene."""
from __future__ import annotations

import contextlib
import io
from pathlib import Path


def print_and_save(print_fn, result, md_path) -> str:
    """Run ``print_fn(result)``, echo what it printed, and write the same text to ``md_path``
    (atomically).  Returns the text."""
    from npr_mi.utils import atomic_path

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        print_fn(result)
    text = buf.getvalue()
    print(text, end="")
    with atomic_path(Path(md_path), suffix=".md") as tmp:
        Path(tmp).write_text(text)
    return text


def bar_panels(path, scenes, modes, panels, value, suptitle: str, tick_labels=None, ylims=None,
               panel_width: float = 4.3) -> None:
    """One PNG of bar-chart panels side by side, a group of bars (one per mode) per scene.

    ``panels`` are ``(title, key)`` pairs; ``value(scene, mode, key)`` gives a bar's height
    (``None`` draws no bar); ``ylims`` maps a key to its y range.  Written atomically.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from npr_mi.utils import atomic_path

    fig, axes = plt.subplots(1, len(panels), figsize=(panel_width * len(panels), 3.6))
    x = np.arange(len(scenes))
    w = 0.76 / len(modes)
    for ax, (title, key) in zip(np.atleast_1d(axes), panels):
        for j, mode in enumerate(modes):
            vals = [value(s, mode, key) for s in scenes]
            ax.bar(x + (j - (len(modes) - 1) / 2) * w, [np.nan if v is None else v for v in vals], w,
                   label=mode)
        ax.set_xticks(x, tick_labels or scenes, rotation=30)
        ax.set_title(title)
        if ylims and key in ylims:
            ax.set_ylim(*ylims[key])
    np.atleast_1d(axes)[0].legend()
    fig.suptitle(suptitle)
    fig.tight_layout()
    with atomic_path(Path(path), suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def scene_dirs(tool: str, data_dir, scene: str, out_dir) -> tuple[Path, Path]:
    """``(dataset folder, output folder)`` of a benchmark's scene: a missing dataset exits with
    one line naming it; the output folder is created."""
    ds = Path(data_dir) / scene
    if not ds.is_dir():
        raise SystemExit(f"{tool}: error: dataset {ds} does not exist (make it with npr-mi dataset)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return ds, out
