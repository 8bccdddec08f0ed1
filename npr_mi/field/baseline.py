"""The emissive-only baseline: a ReLU field (density + spherical-harmonic colour, no shading).

The classic recipe of ReLU fields / Plenoxels: a trilinear grid of σ (read
through a ReLU) and of per-voxel SH colour coefficients, emission–absorption
rendering, photometric and mask losses, coarse to fine.  It is fitted with the
same loop, rays, schedule and visual-hull initialisation as the inverse-rendering
fit (:func:`npr_mi.field.fit.fit_field` with ``kind="emissive"``), so the two
differ only in the forward model: what inverse rendering costs, and what it
gains in normals, depth and albedo.
"""
from __future__ import annotations

from .config import FitConfig, preset as make_preset
from .fit import FitData, FitResult, fit_field


def baseline_config(config: FitConfig | None = None, sh_degree: int = 1) -> FitConfig:
    """The baseline's config: ``config`` (default preset) with SH colour of ``sh_degree``.

    Loss terms that need shading (normal consistency) are switched off; the albedo
    TV weight applies to the SH grid's absence and is irrelevant.
    """
    cfg = config or make_preset("default")
    w = cfg.weights.__class__(**{**cfg.weights.__dict__, "normal": 0.0, "tv_albedo": 0.0})
    return cfg.replace(sh_degree=int(sh_degree), weights=w, specular=False)


def fit_baseline(data: FitData, config: FitConfig | None = None, seed: int = 0,
                 sh_degree: int = 1, callback=None) -> FitResult:
    """Fit the emissive ReLU-field baseline to ``data`` (see :func:`~npr_mi.field.fit.fit_field`)."""
    return fit_field(data, baseline_config(config, sh_degree), seed=seed, kind="emissive",
                     specular=False, callback=callback, desc="baseline")
