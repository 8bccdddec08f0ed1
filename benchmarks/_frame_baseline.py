"""The frame path as it was before :mod:`npr_mi.frame` was tuned, loaded from git, for same-process baselines.

:func:`load_baseline` writes the modules of the frame path at :data:`BASELINE_COMMIT` (the AOV
march, the shading of AOVs, the scan, the volume creases, strokes, compositing) into a
temporary package ``npr_frame_base`` and imports it; :func:`baseline_frame` composes one frame
the way ``npr_mi.stylize.render_views`` did then (render_aovs → shade_aovs → draw_lines).
Modules outside the frame path (the field, its normals and quadrature) are the current ones.
"""
from __future__ import annotations

import importlib
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The commit whose frame path is the baseline.
BASELINE_COMMIT = "8be2cd3d262af608910482a5b1700df4c64c2f35"

_FILES = {  # path in the repository → module of the baseline package, with import rewrites
    "npr_mi/edges/image.py": ("edges/image.py", ()),
    "npr_mi/edges/strokes.py": ("edges/strokes.py", ()),
    "npr_mi/edges/compose.py": ("edges/compose.py", ()),
    "npr_mi/edges/scan.py": ("edges/scan.py", (("from ..data.cameras", "from npr_mi.data.cameras"),)),
    "npr_mi/edges/lines.py": ("edges/lines.py", (("from ..field.march", "from ..march"),)),
    "npr_mi/edges/creases.py": ("edges/creases.py", (("from npr_mi.field.march", "from ..march"),)),
    "npr_mi/field/march.py": ("march.py", (("from .normals", "from npr_mi.field.normals"),
                                           ("from .quadrature", "from npr_mi.field.quadrature"))),
    "npr_mi/shading/field.py": ("shade.py", (("from .formulas", "from npr_mi.shading.formulas"),
                                             ("from .lights", "from npr_mi.shading.lights"))),
}
_TMP = None


def load_baseline(commit: str = BASELINE_COMMIT):
    """Import the baseline frame modules; returns the package ``npr_frame_base``."""
    global _TMP
    if "npr_frame_base" in sys.modules:
        return sys.modules["npr_frame_base"]
    _TMP = tempfile.TemporaryDirectory(prefix="npr_frame_base_")
    pkg = Path(_TMP.name) / "npr_frame_base"
    (pkg / "edges").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "edges" / "__init__.py").write_text("")
    for src, (dst, rewrites) in _FILES.items():
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{src}"], check=True,
                              capture_output=True, text=True).stdout
        for old, new in rewrites:
            if old not in text:
                raise RuntimeError(f"baseline {src}: expected {old!r}")
            text = text.replace(old, new)
        (pkg / dst).write_text(text)
    sys.path.insert(0, _TMP.name)
    base = importlib.import_module("npr_frame_base")
    for m in ("march", "shade", "edges.lines", "edges.scan", "edges.creases"):
        importlib.import_module(f"npr_frame_base.{m}")
    return base


def baseline_frame(field, camera, style, params, light, lines, background=(1.0, 1.0, 1.0), has_roughness=True):
    """One frame as ``render_views`` made it at :data:`BASELINE_COMMIT` (linear RGB (H, W, 3))."""
    base = load_baseline()
    march, shade, elines = base.march, base.shade, sys.modules["npr_frame_base.edges.lines"]
    cfg = elines.LinesConfig(**lines.to_dict()).validate()
    names = shade.needed_aovs(params, light, has_roughness) if style != "lines" else ()
    names = tuple(dict.fromkeys(names + cfg.aovs()))
    aovs = march.render_aovs(field, camera, aovs=names) if names else {}
    img = shade.shade_aovs(aovs, params, light, camera, background) if style != "lines" else None
    return elines.draw_lines(img, style, camera, aovs, field, cfg, background=background)
