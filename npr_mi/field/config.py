"""Typed configuration of a field fit: schedule, loss weights and learning rates per preset.

A :class:`FitConfig` says how a field was made; it is stored (as a plain dict,
see :meth:`FitConfig.to_dict`) in the fit file and in the eval JSON.

Presets
-------
``fast``
    32³ → 64³, few iterations: previews and tests of the pipeline.
``default``
    32³ → 64³ → 128³: the accuracy targets are stated for this preset.
``quality``
    As ``default`` with more iterations and rays per batch.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field as dc_field

PRESETS = ("fast", "default", "quality")


@dataclass
class LossWeights:
    """Weights of the fit objective (0 switches a term off and skips its work).

    Attributes
    ----------
    photometric : float
        L1 between rendered and reference RGB (both composited over the known background).
    alpha : float
        L1 between rendered opacity and the reference alpha mask.
    tv_sigma, tv_albedo : float
        Total variation (mean squared forward differences) of σ and albedo grids.
    normal : float
        Normal consistency: penalises gradient normals facing away from the camera,
        ``Σ_i w_i max(0, n_i · ω)²`` over the samples of a ray (ω the ray direction).
    entropy : float
        Binary entropy of the ray opacity, pushing it towards 0 or 1.
    normal_prior : float
        Refinement stage with a learned normal grid (``lr_normal > 0``): mean squared
        distance of the grid to the smoothed-σ normals it starts from (TensoIR's
        predicted-normal term).
    """

    photometric: float = 1.0
    alpha: float = 1.0
    tv_sigma: float = 1e-6
    tv_albedo: float = 1e-3
    normal: float = 1e-3
    entropy: float = 1e-3
    normal_prior: float = 1.0


@dataclass
class FitConfig:
    """Everything that decides the outcome of a fit.

    Attributes
    ----------
    preset : str
        Name of the preset this config was made from (informative).
    resolutions : tuple of int
        Grid resolution of each coarse-to-fine stage (voxels per axis).
    iterations : tuple of int
        Optimiser steps per stage.
    batch_rays : int
        Rays per optimiser step, drawn at random over all training pixels that hit the box.
    lr_sigma, lr_albedo, lr_roughness, lr_sh, lr_light : float
        Adam learning rates of the first stage.
    lr_decay_per_stage : float
        Factor applied to every learning rate at each new stage.
    step_scale : float
        Ray-marching step in voxels of the current stage.
    sigma_init : float
        Density given to the visual hull at initialisation (per world unit).
    hull_threshold : float
        A voxel belongs to the visual hull if its projection has alpha above this in every view.
    hull_carve : bool
        Keep σ at zero outside the (dilated) visual hull throughout the fit (no floaters).
    normal_grid_blur : float
        Store a normal grid from the gradient of the saturated occupancy (see
        ``normal_sigma_sat``) smoothed by a Gaussian of this many voxels of a 64³ grid
        (scaled with the final resolution: 1.5 voxels at 128³); 0: no normal grid
        (renderers then use σ's cubic gradient).
    normal_sigma_sat : float
        Density (per world unit) at which a voxel counts as fully occupied when the
        normal grid is derived from σ (see :func:`npr_mi.field.fit.smoothed_normals`).
    refine_iterations : int
        After the last stage, this many steps of a shading-refinement stage: σ frozen, the
        samples shaded with the field's normal grid (the smoothed occupancy's, see
        ``normal_grid_blur``) instead of σ's finite differences, and albedo and roughness
        fitted again to the photometric loss, so that they agree with the normals every
        renderer uses.  0: no refinement.
    lr_normal : float
        Adam learning rate of the normal grid in the refinement stage; 0 keeps it fixed (no
        gradient work).  Above 0 the grid is learned (TensoIR-style), held near its start by
        ``weights.normal_prior``.
    specular : bool
        Fit a roughness grid and a specular lobe (forced off for diffuse-only datasets).
    fixed_f0 : float
        Normal-incidence Fresnel reflectance of the specular lobe.
    light_grid_res : int
        Maximum resolution of the light-transmittance (shadow) grids.
    shadow_refresh : int
        Refresh the shadow grids every this many iterations (and at each stage).
    ambient_occlusion : bool
        Also shade the constant ambient with an occlusion grid (mean transmittance over 16
        directions, refreshed with the shadow grids).  Off by default: constant ambient then
        costs no march at all.
    background : tuple of float
        Known background radiance behind the object (linear RGB).
    sh_degree : int
        Degree of the spherical-harmonic environment fitted when lights are unknown,
        and of the colour of the emissive baseline.
    fit_sun : bool
        With unknown lights, also fit one directional light.
    weights : LossWeights
        Loss weights.
    tv_every : int
        Apply the total-variation terms every this many steps, with the weight multiplied
        by it (the same mean gradient): over full 128³ grids they took ~43 % of a step.
    frozen : tuple of str
        Parameters kept fixed (no gradient work), e.g. ``("albedo",)``.
    """

    preset: str = "default"
    resolutions: tuple = (32, 64, 128)
    iterations: tuple = (200, 250, 250)
    batch_rays: int = 8192
    lr_sigma: float = 4.0
    lr_albedo: float = 0.02
    lr_roughness: float = 0.02
    lr_sh: float = 0.02
    lr_light: float = 0.02
    lr_decay_per_stage: float = 0.5
    step_scale: float = 0.75
    sigma_init: float = 40.0
    hull_threshold: float = 0.5
    hull_carve: bool = True
    normal_grid_blur: float = 0.75
    normal_sigma_sat: float = 20.0
    refine_iterations: int = 0
    lr_normal: float = 0.0
    specular: bool = True
    fixed_f0: float = 0.04
    light_grid_res: int = 128
    shadow_refresh: int = 100
    ambient_occlusion: bool = False
    background: tuple = (1.0, 1.0, 1.0)
    sh_degree: int = 2
    fit_sun: bool = True
    weights: LossWeights = dc_field(default_factory=LossWeights)
    tv_every: int = 1
    frozen: tuple = ()

    def __post_init__(self):
        if isinstance(self.weights, dict):
            self.weights = LossWeights(**self.weights)
        self.resolutions = tuple(int(r) for r in self.resolutions)
        self.iterations = tuple(int(i) for i in self.iterations)
        self.background = tuple(float(b) for b in self.background)
        self.frozen = tuple(self.frozen)
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field."""
        if not self.resolutions or any(r < 2 for r in self.resolutions):
            raise ValueError(f"resolutions: expected resolutions >= 2, got {self.resolutions}")
        if len(self.iterations) != len(self.resolutions) or any(i < 0 for i in self.iterations):
            raise ValueError(f"iterations: expected {len(self.resolutions)} non-negative counts, "
                             f"got {self.iterations}")
        if self.batch_rays < 1:
            raise ValueError(f"batch_rays: must be >= 1, got {self.batch_rays}")
        if self.refine_iterations < 0:
            raise ValueError(f"refine_iterations: must be >= 0, got {self.refine_iterations}")
        if self.refine_iterations > 0 and self.normal_grid_blur <= 0:
            raise ValueError("refine_iterations: needs normal_grid_blur > 0 (the grid it starts from)")
        if not self.normal_sigma_sat > 0:
            raise ValueError(f"normal_sigma_sat: must be > 0, got {self.normal_sigma_sat}")
        if self.tv_every < 1:
            raise ValueError(f"tv_every: must be >= 1, got {self.tv_every}")
        if self.step_scale <= 0:
            raise ValueError(f"step_scale: must be > 0, got {self.step_scale}")
        if len(self.background) != 3:
            raise ValueError(f"background: expected 3 values, got {self.background}")
        if self.sh_degree not in (0, 1, 2):
            raise ValueError(f"sh_degree: must be 0, 1 or 2, got {self.sh_degree}")
        bad = set(self.frozen) - {"sigma", "albedo", "roughness", "sh", "env", "sun", "normal"}
        if bad:
            raise ValueError(f"frozen: unknown parameter(s) {sorted(bad)}")
        for k, v in dataclasses.asdict(self.weights).items():
            if not v >= 0:
                raise ValueError(f"weights.{k}: must be >= 0, got {v}")

    def to_dict(self) -> dict:
        """A JSON-serialisable dict (inverse: :meth:`from_dict`)."""
        d = dataclasses.asdict(self)
        d["resolutions"] = list(self.resolutions)
        d["iterations"] = list(self.iterations)
        d["background"] = list(self.background)
        d["frozen"] = list(self.frozen)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "FitConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"fit config: unknown key(s) {sorted(unknown)}")
        return cls(**d)

    def replace(self, **kw) -> "FitConfig":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **kw)


def preset(name: str = "default", **overrides) -> FitConfig:
    """The :class:`FitConfig` of preset ``name`` (``fast``, ``default``, ``quality``) with ``overrides``."""
    if name == "fast":
        cfg = FitConfig(preset="fast", resolutions=(32, 64), iterations=(150, 150), batch_rays=4096)
    elif name == "default":
        cfg = FitConfig(preset="default", refine_iterations=60, tv_every=4)
    elif name == "quality":
        cfg = FitConfig(preset="quality", resolutions=(32, 64, 128), iterations=(300, 400, 600),
                        batch_rays=16384, refine_iterations=150, tv_every=4)
    else:
        raise ValueError(f"preset: expected one of {', '.join(PRESETS)}, got {name!r}")
    return cfg.replace(**overrides) if overrides else cfg
