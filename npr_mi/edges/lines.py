"""Lines of one view: the detectors chained, and their configuration (what ``npr-mi render --edges`` calls)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field as dc_field

import numpy as np

from .compose import compose_gooch, compose_lines, compose_toon
from .creases import CreaseConfig, field_creases
from .image import depth_edges, normal_edges
from .scan import ScanConfig, scan
from .strokes import depth_range, strokes

#: Silhouette detectors of :func:`lines_for_view`.
EDGE_METHODS = ("none", "sobel", "canny", "scan-sigma", "scan-opacity")
#: Crease detectors of :func:`lines_for_view`.
CREASE_METHODS = ("none", "sobel", "canny", "volume")
#: Spot distances of the strokes.
LINE_STYLES = ("euclidean", "manhattan")


def _mask_of(aovs, depth):
    if aovs is not None and aovs.get("opacity") is not None:
        op = np.asarray(aovs["opacity"], dtype=np.float32)
        return (op[..., 0] if op.ndim == 3 else op) > 0.5
    return np.isfinite(depth) & (depth > 0)


def lines_for_view(field, camera, edges: str = "scan-opacity", creases: str = "none",
                   line_weight=(1.0, 1.0), line_style: str = "euclidean", aovs: dict | None = None,
                   scan_config: ScanConfig | None = None, crease_weight=None,
                   crease_config: CreaseConfig | None = None, ridge_valley: bool = True) -> dict:
    """Silhouette and crease strokes of one view.

    Parameters
    ----------
    field : npr_mi.field.Field or None
        The field (needed by the scan, and to render AOVs when ``aovs`` lacks them).
    camera : npr_mi.data.cameras.Camera
        The view.
    edges : {"none", "sobel", "canny", "scan-sigma", "scan-opacity"}
        Silhouette detector.
    creases : {"none", "sobel", "canny", "volume"}
        Crease detector: on the normal map (``sobel``, ``canny``) or on the field's own normals
        at the visible surface points (``volume``, :func:`npr_mi.edges.creases.field_creases`).
    line_weight : (float, float)
        ``(a, b)``: line widths in pixels at the nearest and farthest object depth (Eq. 11).
    line_style : {"euclidean", "manhattan"}
        Spot distance (Eq. 12 / Eq. 13).
    aovs : dict, optional
        ``depth`` (H, W), ``normal`` (H, W, 3), ``opacity`` (H, W) maps of this view; missing ones
        are rendered with ``npr_mi.field.march.render_aovs`` when needed.
    scan_config : ScanConfig, optional
        Scan parameters (its ``mode`` is set from ``edges``).
    crease_weight : (float, float), optional
        Widths of crease lines; default ``line_weight``.
    crease_config : CreaseConfig, optional
        Parameters of the ``volume`` crease detector (``crease_angle``, ``offset``, ...).
    ridge_valley : bool
        Also make the ``ridge`` and ``valley`` strokes (False: leave them ``None``).

    Returns
    -------
    dict
        ``silhouette`` and ``crease``: (H, W) float32 stroke intensities (``None`` when not asked
        for); ``silhouette_lines``, ``crease_lines``: the (H, W) bool line maps; ``d_range``: the
        object's depth range used for the widths; ``scan``: the :class:`ScanResult` or ``None``;
        ``crease_kind``: (H, W) int8, +1 ridge / −1 valley on the ``volume`` crease lines, and
        ``ridge``, ``valley``: their stroke intensities apart, for styles that draw them
        differently (``None`` for the other detectors).
    """
    if edges not in EDGE_METHODS:
        raise ValueError(f"edges: expected one of {', '.join(EDGE_METHODS)}, got {edges!r}")
    if creases not in CREASE_METHODS:
        raise ValueError(f"creases: expected one of {', '.join(CREASE_METHODS)}, got {creases!r}")
    if line_style not in LINE_STYLES:
        raise ValueError(f"line_style: expected one of {', '.join(LINE_STYLES)}, got {line_style!r}")
    a, b = parse_line_weight(line_weight)
    ca, cb = (a, b) if crease_weight is None else parse_line_weight(crease_weight)

    need = set()
    if edges in ("sobel", "canny"):
        need |= {"depth", "opacity"}
    if creases == "volume":
        if field is None:
            raise ValueError("field: the volume crease detector needs a field")
        need |= {"opacity", "depth"}
    elif creases != "none":
        need |= {"normal", "opacity", "depth"}
    aovs = dict(aovs or {})
    missing = tuple(k for k in ("depth", "normal", "opacity") if k in need and aovs.get(k) is None)
    if missing:
        if field is None:
            raise ValueError(f"aovs: missing {', '.join(missing)} and no field to render them from")
        from ..field.march import render_aovs

        aovs.update(render_aovs(field, camera, aovs=missing))

    res = None
    sil = None
    sil_depth = None
    d_rng = None
    if edges.startswith("scan"):
        if field is None:
            raise ValueError(f"field: the {edges} detector needs a field")
        cfg = ScanConfig(**(scan_config.to_dict() if scan_config is not None else {}))
        cfg.mode = "sigma" if edges == "scan-sigma" else "opacity"
        res = scan(field, camera, config=cfg)
        sil, sil_depth = res.silhouette, res.depth
        d_rng = depth_range(res.surface_depth, res.occupied)
    if aovs.get("depth") is not None:
        depth = np.asarray(aovs["depth"], dtype=np.float32)
        depth = depth[..., 0] if depth.ndim == 3 else depth
        mask = _mask_of(aovs, depth)
        if d_rng is None:
            d_rng = depth_range(depth, mask)
        if edges in ("sobel", "canny"):
            sil = depth_edges(depth, mask, method=edges)
            sil_depth = depth
    crease_lines = None
    crease_kind = None
    if creases == "volume":
        cr = field_creases(field, camera, depth, _mask_of(aovs, depth), config=crease_config, full_angle=False)
        crease_lines, crease_kind = cr.lines, cr.kind
        if sil is not None:
            crease_lines &= ~sil
            crease_kind = crease_kind * crease_lines
    elif creases != "none":
        crease_lines = normal_edges(aovs["normal"], _mask_of(aovs, depth), method=creases, depth=depth)
        if sil is not None:
            crease_lines &= ~sil
    d_rng = d_rng if d_rng is not None else (0.0, 0.0)
    out = {"silhouette": None, "crease": None, "silhouette_lines": sil, "crease_lines": crease_lines,
           "d_range": d_rng, "scan": res, "crease_kind": crease_kind, "ridge": None, "valley": None}
    if sil is not None:
        out["silhouette"] = strokes(sil, sil_depth, a, b, d_rng, line_style)
    if crease_lines is not None:
        out["crease"] = strokes(crease_lines, depth, ca, cb, d_rng, line_style)
    if crease_kind is not None and ridge_valley:
        for name, k in (("ridge", 1), ("valley", -1)):
            out[name] = strokes(crease_lines & (crease_kind == k), depth, ca, cb, d_rng, line_style)
    return out


@dataclass
class LinesConfig:
    """Which lines a stylised render draws, and how (serialisable with :meth:`to_dict`).

    Attributes
    ----------
    edges : str
        Silhouette detector, one of :data:`EDGE_METHODS`.
    creases : str
        Crease detector, one of :data:`CREASE_METHODS`.
    line_weight : (float, float)
        Widths ``a, b`` in pixels at the nearest / farthest object depth (Eq. 11).
    line_style : str
        ``euclidean`` or ``manhattan`` spots.
    scan : dict
        :class:`ScanConfig` fields for the scan detectors (``mode`` follows ``edges``).
    crease : dict
        :class:`~npr_mi.edges.creases.CreaseConfig` fields for ``creases="volume"``
        (``crease_angle`` in degrees, default 30; ``offset`` in voxels, ...).
    """

    edges: str = "none"
    creases: str = "none"
    line_weight: tuple = (1.0, 1.0)
    line_style: str = "euclidean"
    scan: dict = dc_field(default_factory=dict)
    crease: dict = dc_field(default_factory=dict)

    def validate(self) -> "LinesConfig":
        if self.edges not in EDGE_METHODS:
            raise ValueError(f"edges: expected one of {', '.join(EDGE_METHODS)}, got {self.edges!r}")
        if self.creases not in CREASE_METHODS:
            raise ValueError(f"creases: expected one of {', '.join(CREASE_METHODS)}, got {self.creases!r}")
        if self.line_style not in LINE_STYLES:
            raise ValueError(f"line_style: expected one of {', '.join(LINE_STYLES)}, got {self.line_style!r}")
        self.line_weight = parse_line_weight(self.line_weight)
        ScanConfig(**{**self.scan, "mode": "opacity"}).validate()
        if not isinstance(self.crease, dict):
            raise ValueError(f"crease: expected a dict of crease parameters, got {self.crease!r}")
        bad = sorted(set(self.crease) - set(CreaseConfig().to_dict()))
        if bad:
            raise ValueError(f"crease: unknown parameter(s) {', '.join(bad)}")
        CreaseConfig(**self.crease).validate()
        return self

    @property
    def active(self) -> bool:
        return self.edges != "none" or self.creases != "none"

    def aovs(self) -> tuple:
        """AOV names the detectors read (the scan reads the field itself)."""
        need = []
        if self.edges in ("sobel", "canny"):
            need += ["depth", "opacity"]
        if self.creases == "volume":
            need += ["depth", "opacity"]
        elif self.creases != "none":
            need += ["depth", "normal", "opacity"]
        return tuple(dict.fromkeys(need))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["line_weight"] = list(self.line_weight)
        return d


def parse_line_weight(spec) -> tuple:
    """``"a,b"``, ``"a"`` or a pair → ``(a, b)`` widths in pixels (finite, >= 0)."""
    try:
        vals = [float(v) for v in (spec.replace(",", " ").split() if isinstance(spec, str) else spec)]
    except (TypeError, ValueError):
        raise ValueError(f"line_weight: expected widths a,b in pixels, got {spec!r}") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or not all(np.isfinite(v) and v >= 0 for v in vals):
        raise ValueError(f"line_weight: expected two finite widths >= 0 (a,b), got {spec!r}")
    return tuple(vals)


def draw_lines(image, style: str, camera, aovs: dict | None, field, config: LinesConfig,
               background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """Lay the lines of ``config`` over a shaded view (or draw them alone for ``style='lines'``).

    Gooch: dark silhouettes and light creases; toon and the other shaded styles: black lines;
    ``lines``: the lines alone on ``background``.  Linear RGB in and out.
    """
    if style != "lines" and not config.active:
        return image
    if config.active:
        out = lines_for_view(field, camera, config.edges, config.creases, config.line_weight,
                             config.line_style, aovs=aovs,
                             scan_config=ScanConfig(**config.scan) if config.scan else None,
                             crease_config=CreaseConfig(**config.crease) if config.crease else None,
                             ridge_valley=False)
        sil, cr = out["silhouette"], out["crease"]
    else:
        sil = cr = None
    if style == "lines":
        return compose_lines(sil, cr, shape=(camera.height, camera.width), background=background)
    if style == "gooch":
        return compose_gooch(image, sil, cr)
    return compose_toon(image, sil, cr)
