"""Lines: image-space detectors, the volumetric silhouette scan, strokes and compositing.

* :mod:`.image` — Sobel/Canny on depth (silhouettes) and normal maps (creases);
* :mod:`.scan` — the volumetric silhouette scan of a density field;
* :mod:`.creases` — crease lines (ridges and valleys) from the field's own normals;
* :mod:`.strokes` — line weight by depth and stroke intensity (Eq. 11–14);
* :mod:`.compose` — laying strokes over shaded images;
* :mod:`.lines` — the detectors chained for one view, and :class:`LinesConfig`.

Ground-truth lines of meshes live in :mod:`npr_mi.data.gt_lines`.
"""
from __future__ import annotations

from .compose import compose_gooch, compose_lines, compose_toon, composite, over  # noqa: F401
from .image import depth_edges, normal_edges, normalize_depth  # noqa: F401
from .scan import ScanConfig, ScanResult, scan  # noqa: F401
from .creases import CreaseConfig, CreaseResult, field_creases  # noqa: F401
from .strokes import depth_range, line_weight, stroke_intensity, strokes  # noqa: F401
from .lines import (  # noqa: F401
    CREASE_METHODS, EDGE_METHODS, LINE_STYLES, LinesConfig, draw_lines, lines_for_view, parse_line_weight,
)

__all__ = [
    "scan", "ScanConfig", "ScanResult", "field_creases", "CreaseConfig", "CreaseResult", "depth_edges", "normal_edges", "normalize_depth",
    "depth_range", "line_weight", "stroke_intensity", "strokes",
    "over", "composite", "compose_gooch", "compose_toon", "compose_lines",
    "lines_for_view", "LinesConfig", "parse_line_weight", "draw_lines",
    "EDGE_METHODS", "CREASE_METHODS", "LINE_STYLES",
]
