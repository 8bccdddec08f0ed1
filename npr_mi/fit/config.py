"""Typed configuration of a field fit: schedule, loss weights, learning rates, and the presets as data.

A :class:`FitConfig` says how a field was made; it is stored (as a plain dict,
see :meth:`FitConfig.to_dict`) in the fit file and in the eval JSON.  Each
field carries its documentation as a docstring right under it.

The presets are complete configs, one column each of :data:`PRESET_TABLE`
(every field of :class:`FitConfig` has a row).  ``FitConfig()`` is the
``default`` preset; :func:`preset_differences` lists, for any preset, exactly
the fields whose values differ from ``default`` (the descriptions in
:data:`PRESET_DESCRIPTIONS` end with that list, generated from the table).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field as dc_field

#: Field boxes a fit may use (:attr:`FitConfig.box`).
BOXES = ("aspect", "cube")

#: Preset names, in the column order of :data:`PRESET_TABLE`.
PRESETS = ("fast", "default", "quality", "baseline", "baseline-fast", "fine", "dense", "lean")


@dataclass
class LossWeights:
    """Weights of the fit objective (0 switches a term off and skips its work).

    Each term is one function of :mod:`npr_mi.fit.losses`.
    """

    photometric: float = 1.0
    """L1 between rendered and reference RGB, both over the known background
    (:func:`~npr_mi.fit.losses.photometric_l1`)."""
    alpha: float = 1.0
    """L1 between the rendered opacity and the reference alpha mask (:func:`~npr_mi.fit.losses.alpha_l1`)."""
    tv_sigma: float = 1e-6
    """Total variation (mean squared forward differences) of the σ grid
    (:func:`~npr_mi.fit.losses.total_variation`), for σ in reference units (see
    :attr:`FitConfig.sigma_init`): the fit divides it by ``k²`` for world densities."""
    tv_albedo: float = 1e-3
    """Total variation of the albedo grid."""
    tv_albedo_l1: float = 1.0
    """L1 total variation of the albedo grid (Charbonnier, ε = :data:`~npr_mi.fit.losses.TV_L1_EPS`,
    scaled to the grid's resolution, see :data:`~npr_mi.fit.losses.TV_L1_RES`), in the stages that
    fit no density (the refinement stage): a step costs its height whatever its width, so an albedo
    that changes in steps (a texture's edges, a part's material) is cheap, and one that absorbs
    shading errors wiggle by wiggle is not.  At 1 (``default``, ``quality``, ``fine``, ``dense``,
    ``lean``) albedo gained 0.4–0.9 dB on the tuning scenes for at most 0.23 dB of test PSNR;
    ``fast`` has no refinement stage and keeps 0.  Beside σ see :attr:`tv_albedo_l1_sigma`."""
    tv_albedo_l1_sigma: float = 0.3
    """The same L1 total variation of the albedo in the stages that fit σ (the grid stages and the
    band), scaled to each stage's grid.  Without it the grid stages paint shading into the albedo
    that the geometry should explain (fandisk's steps became bands of albedo).  At 0.3 (``default``,
    ``quality``, ``fine``, ``dense``) the tuning scenes' albedo gained 0.2–2.3 dB and their normals
    0.1–0.3° for up to 0.7 dB of test PSNR; at 1 cow's albedo lost 1 dB and bricks' 1.7 dB.  In
    ``fast`` (0.3 too) every shipped scene's albedo gained 0.5–2.4 dB, normals moved by at most
    0.35°, at the same fit time.  It slows the band's opening of a thin gap (two slabs 3 fine voxels
    apart on a 32³ lattice: 300 band steps instead of 100).  0 in ``lean`` and the frozen baselines."""
    normal: float = 1e-3
    """Normal consistency: ``Σ_i w_i max(0, n_i · ω)²`` over the samples of a ray, ω the ray
    direction (:func:`~npr_mi.fit.losses.normal_consistency`, back-propagated inside the march)."""
    entropy: float = 1e-3
    """Binary entropy of the ray opacity, pushing it towards 0 or 1 (:func:`~npr_mi.fit.losses.opacity_entropy`)."""
    normal_prior: float = 1.0
    """Refinement stage with a learned normal grid (``lr_normal > 0``): mean squared distance of
    the grid to the smoothed-σ normals it starts from (:func:`~npr_mi.fit.losses.normal_prior`)."""
    env_negativity: float = 1.0
    """Unknown lights: mean squared negative part of the SH environment's radiance over a sphere
    of directions (:func:`~npr_mi.fit.losses.env_negativity`): the environment emits, never absorbs."""
    env_directional: float = 0.02
    """Unknown lights: energy of the SH environment's band 2 relative to its constant band
    (:func:`~npr_mi.fit.losses.env_directional`), so that a concentrated light goes to the sun,
    whose shadows are modelled, instead of into an unshadowed environment.  A sun's lobe fills
    bands 1 and 2; a sky that is brighter at the zenith than at the ground is band 1 (a
    hemisphere's band 2 is zero), which this term leaves to :attr:`env_gradient`."""
    env_gradient: float = 0.0
    """Unknown lights: energy of the SH environment's band 1 (a gradient across the sphere)
    relative to its constant band (:func:`~npr_mi.fit.losses.env_directional` with
    ``bands=(1,)``).  0 in the fitting presets: held at 0.02 like band 2 it sent a sky's gradient
    into the sun (bunny: sun 15.5° off and 3.4× too bright, albedo 16.4 dB; free: 7.5°, 22.2 dB), at a
    cost of 0.1–0.7 dB on the scenes lit by a sun and a constant ambient.  0.02 in the frozen
    baselines (every band alike, as before)."""
    albedo_shading: float = 10.0
    """Unknown lights: squared slope of the albedo's relative luminance regressed on the relative
    diffuse light over the surface voxels (:func:`~npr_mi.fit.losses.albedo_shading_slope`).  An
    object's albedo does not depend on how brightly a part of it is lit; without this term the fit
    may explain the images with a sun too weak and an ambient too bright, compensated by a brighter
    albedo on the lit side (fandisk: 15 dB albedo, sun 10° off).  Measured within colours
    (:attr:`FitConfig.albedo_shading_by_colour`).  Evaluated every ``tv_every``-th step; with
    known lights the light is given and the term is not used."""
    sun_near: float = 0.0
    """Unknown lights with :attr:`FitConfig.fit_sun_distance`: ``u²`` of the fitted sun's nearness
    ``u`` (0 at infinity).  0 in every preset: 0.01 held spot's sun at ``u`` 0.011 (from 0.049) but
    primitives' point light at 0.069 (from 0.416; albedo 26.22 dB for 28.79)."""
    light_white: float = 0.2
    """Unknown lights: squared relative deviation from grey of the environment's and of the sun's
    RGB (:func:`~npr_mi.fit.losses.light_white_balance`); resolves the albedo–light colour ambiguity
    in favour of white lights and coloured albedo."""


#: Values of :attr:`FitConfig.light_init`.
LIGHT_INITS = ("data", "fixed")

_FROZEN_NAMES = {"sigma", "albedo", "roughness", "env", "sun", "normal"}


@dataclass
class FitConfig:
    """Everything that decides the outcome of a fit.  ``FitConfig()`` is the ``default`` preset."""

    preset: str = "default"
    """Name of the preset this config was made from (informative)."""
    resolutions: tuple = (32, 64, 128)
    """Grid resolution of each coarse-to-fine stage: voxels along the box's largest side (the
    other axes get as many as cubic voxels need, see ``box``)."""
    box: str = "aspect"
    """The field box when ``--bbox`` does not give one: ``aspect``, the object's box padded by 6 %
    of its largest side, in whole voxels of the first stage (grids of cubic voxels that spend
    none on empty axes: spot's 128³ stage holds 76 × 128 × 128 voxels, 0.59 of 128³, truss's
    128 × 36 × 40, 0.09), and a ray batch draws fewer pixels off the object;
    ``cube``, a cube around the object (grids of ``R``³ voxels, the frozen baselines)."""
    rays_in_support: bool = True
    """Draw each step's rays only among those that can meet density in the stage (a sample in
    its support, or a non-zero target alpha): the others have zero loss and gradient at every
    step (:func:`~npr_mi.fit.loop.rays_meeting`)."""
    iterations: tuple = (200, 250, 250)
    """Optimiser steps per stage."""
    batch_rays: int = 8192
    """Rays per optimiser step, drawn at random over all training pixels that hit the box."""
    lr_sigma: float = 4.0
    """Adam learning rate of σ in the first stage, in reference units (see ``sigma_init``;
    the fit multiplies it by ``k``)."""
    lr_albedo: float = 0.02
    """Adam learning rate of the albedo grid in the first stage."""
    lr_roughness: float = 0.02
    """Adam learning rate of the roughness grid in the first stage."""
    lr_light: float = 0.02
    """Adam learning rate of the unknown-light parameters (SH environment, sun direction and irradiance)."""
    lr_decay_per_stage: float = 0.5
    """Factor applied to every learning rate at each new grid stage."""
    step_scale: float = 1.0
    """Longest ray-marching segment, in voxels of the current stage.  One voxel in ``default``
    (against 0.75: at most 0.1 dB and 0.1° on the tuning scenes, 13–23 % less fit time) and in
    ``fast``, whose 100 + 100 steps at one voxel still score above ``baseline-fast`` (150 + 150 at
    0.75) on six scenes but fandisk's albedo (0.2–0.3 dB lower); 0.75 in ``quality`` and in the frozen
    baselines."""
    sigma_init: float = 40.0
    """Density given to the visual hull at initialisation, in reference units: per unit length
    of the world rescaled so that the field box's largest side is 2.12 (:mod:`npr_mi.field.units`).
    The fit uses ``k × sigma_init`` with ``k = 2.12 / side``, i.e. the same optical depth per
    voxel whatever the scene's scale.  The same holds for every density setting of the fit
    (``lr_sigma``, ``normal_sigma_sat``, ``weights.tv_sigma``)."""
    hull_threshold: float = 0.5
    """A voxel belongs to the visual hull if its projection has alpha above this in every view."""
    hull_carve: bool = True
    """Keep σ at zero outside the (dilated) visual hull throughout the fit (no floaters)."""
    normal_grid_blur: float = 0.75
    """Store a normal grid from the gradient of the saturated occupancy (see ``normal_sigma_sat``)
    smoothed by a Gaussian of this many voxels of a 64³ grid (scaled with the final resolution:
    1.5 voxels at 128³); 0: no normal grid (renderers then use σ's cubic gradient)."""
    normal_sigma_sat: float = 20.0
    """Density (reference units, see ``sigma_init``) at which a voxel counts as fully occupied when
    the normal grid is derived from σ (see :func:`npr_mi.field.normals.smoothed_normals`)."""
    refine_iterations: int = 60
    """After the last grid stage, this many steps of a shading-refinement stage: σ frozen, the
    samples shaded with the field's normal grid (the smoothed occupancy's, see ``normal_grid_blur``)
    instead of σ's finite differences, and albedo and roughness fitted again to the photometric
    loss, so that they agree with the normals every renderer uses.  0: no refinement."""
    band_factor: int = 2
    """After the last grid stage, a stage of ``band_iterations`` steps that refines σ (and, with
    ``band_albedo``, the albedo) on
    a lattice this many times finer, stored only in the bricks around the surface (the sparse
    band, :mod:`npr_mi.field.band`); the refinement stage then shades with the band's normals.
    0: no band."""
    band_iterations: int = 100
    """Steps of the band stage (with ``band_factor`` > 0)."""
    lr_band: float = 0.125
    """Adam learning rate of the band's σ residual (reference units, see ``sigma_init``).  Adam moves
    every texel by about this much per step whatever its gradient, and the band has ~4× the
    texels of the grid on the same surface: at the last grid stage's rate the band stage raised
    the loss of smooth objects (cow: +5 % in 20 steps)."""
    band_albedo: bool = False
    """Also refine the albedo on the band's lattice (off: the band refines σ, and the albedo grid
    goes on being fitted at the last grid resolution)."""
    band_normal_blur: float = 0.75
    """Blur of the band's normal grid, in voxels of a 64³ grid (as ``normal_grid_blur``), when
    ``normal_filter_passes`` is 0."""
    normal_filter_passes: int = 8
    """Passes of the crease-preserving (bilateral) filter that makes a fit's normal grids, the
    dense grid's and the band's (:func:`npr_mi.field.normals.filtered_normals`); 0: a Gaussian
    alone (``normal_grid_blur``, ``band_normal_blur``).  ``fast`` keeps 0: at its 64³ the
    filter's ball has radius 1 and the normals got worse on spot and primitives (7.8 → 8.9°,
    9.0 → 10.0°) for fandisk's gain (15.4 → 14.5°)."""
    normal_filter_blur: float = 0.4
    """Gaussian blur before the filter's passes, in voxels of a 64³ grid."""
    normal_filter_spread: float = 0.75
    """Spatial standard deviation of the filter, in voxels of a 64³ grid (its ball's radius is
    the next whole number of the grid's voxels)."""
    normal_filter_range: float = 15.0
    """Range parameter of the filter, in degrees: a neighbour whose normal is this far off weighs
    1/e of one facing the same way."""
    lr_normal: float = 0.0
    """Adam learning rate of the normal grid in the refinement stage; 0 keeps it fixed (no gradient
    work).  Above 0 the grid is learned (TensoIR-style), held near its start by ``weights.normal_prior``."""
    normal_opacity: float = 0.15
    """Where the normal grid shades (the refinement stage, and the fitted field's renders): each
    sample past a ray's entry into the surface — its opacity reaching this level — is shaded with
    the normal read at the entry, as the normal AOV reads it (:data:`npr_mi.field.march.NORMAL_OPACITY`);
    0: every sample with its own normal (the frozen baselines, and a fit that learns the grid,
    ``lr_normal > 0``, whose gradient would otherwise reach the grid at the entries alone)."""
    specular: bool = True
    """Fit a roughness grid and a specular lobe (forced off for diffuse-only datasets)."""
    fixed_f0: float = 0.04
    """Normal-incidence Fresnel reflectance of the specular lobe."""
    env_specular: bool = True
    """With the specular lobe: the lobe reflects the ambient and the environment too, not only the
    direct lights (``E_s(n·ω_o, r) L(ω_r) A``: the lobe's directional albedo, the ambient's and the
    environment's radiance from the mirror direction, the occlusion the diffuse ambient sees;
    :func:`npr_mi.field.shading_model.ggx_env_albedo_table`).  A glossy surface under a uniform
    ambient sends back a grey, view-dependent share of it (3 % of teapot's radiance, twice its
    sun's specular) that a model without it paints into the albedo: with it the default's albedo
    gained 0.25–2.0 dB with known lights on the glossy scenes (spot −0.1), at 1 % of the fit's
    time.  Off in the frozen baselines."""
    light_grid_res: int = 128
    """Maximum resolution of the light-transmittance (shadow) grids."""
    shadow_refresh: int = 100
    """Refresh the shadow grids every this many iterations (and at each stage)."""
    ambient_occlusion: bool = True
    """Shade the constant ambient (and a fitted environment) with the field's cosine-weighted
    visibility, a grid (:mod:`npr_mi.field.transport`) refreshed at the start of the stages coarser
    than ``transport_res`` and of the band, and halfway through the refinement.  Off in ``fast``,
    ``lean`` and the baselines: the ambient then costs no march at all."""
    interreflection: bool = True
    """Add the light of one bounce off the field's own surface (its diffuse radiance gathered over
    the hemisphere), a grid marched in the same pass as the occlusion, when the occlusion's is.
    Off in ``fast``, ``lean`` and the baselines."""
    transport_directions: int = 32
    """Gathering directions per lattice point of the occlusion and one-bounce grids."""
    transport_res: int = 128
    """Maximum resolution of the occlusion and one-bounce grids (they vary slowly, and one refresh
    marches ``transport_directions`` rays per lattice point near the surface: 4.0 s at 128 on
    spot, ``benchmarks/transport.py``)."""
    background: tuple = (1.0, 1.0, 1.0)
    """Known background radiance behind the object (linear RGB)."""
    sh_degree: int = 2
    """Degree of the spherical-harmonic environment fitted when lights are unknown."""
    fit_sun: bool = True
    """With unknown lights, also fit one directional light."""
    fit_sun_distance: bool = True
    """With the fitted sun: also fit its distance, so that it may become a point light near the
    object (nearness ``u = R / d`` from 0, a sun at infinity, to
    :data:`~npr_mi.shading.lights.SUN_NEAR_MAX`; ``R`` half the box's diagonal).  Each point is
    lit and shadowed from its own direction toward the light; a fit saves the sun as the light it
    is in ``meta["sun_light"]`` (``directional``, or ``point``).
    Hidden lights, default preset: primitives' point light is found at 0.81 of its distance and
    its albedo goes 25.70 → 28.79 dB (25.61 → 28.79 with a second seed), the held-out point-lit meshes gain 0.43–0.96 dB;
    a sun stays at or near infinity (``u`` ≤ 0.05), teapot losing 0.24–0.29 dB by its drift.
    Off in the frozen baselines."""
    light_init: str = "data"
    """Stage-0 lights of an unknown-light fit: ``data`` estimates the sun direction and the
    irradiances from the training pixels (a least-squares degree-1 irradiance fit on the visual
    hull's normals, see :func:`npr_mi.fit.params.estimate_lights`); ``fixed`` starts from a sun
    overhead and a grey environment."""
    albedo_shading_by_colour: bool = True
    """Unknown lights: measure ``weights.albedo_shading``'s slope within soft colour groups of the
    albedo (grey and six hues, :func:`~npr_mi.fit.losses.colour_groups`), not over the whole
    object: parts of different colours that a light happens to reach unequally keep their
    brightness, and within one colour the albedo still may not follow the light.  With hidden
    lights the held-out meshes' albedo gained 0.05–0.45 dB (cow 0.4 dB with two seeds), the tuning
    scenes' moved by −0.24 to +0.14 dB over two seeds; a single-colour object has one group (fandisk
    22.48 → 22.24 dB, within the spread of runs).
    Off in the frozen baselines (one slope over every surface voxel, as before)."""
    weights: LossWeights = dc_field(default_factory=LossWeights)
    """Loss weights (:class:`LossWeights`)."""
    tv_every: int = 4
    """Apply the total-variation terms every this many steps, with the weight multiplied by it
    (the same mean gradient): over full 128³ grids they took ~43 % of a step."""
    plateau: float = 0.0
    """Stop a stage once its loss flattens: from step ``2·plateau_window`` on, when the mean ray loss
    of the last ``plateau_window`` steps lies less than this fraction below the mean of the
    ``plateau_window`` steps before them.  0: every stage runs all its ``iterations``."""
    plateau_window: int = 40
    """Steps per window of the ``plateau`` test."""
    frozen: tuple = ()
    """Parameters kept fixed (no gradient work), a subset of
    ``sigma, albedo, roughness, env, sun, normal``."""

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
        if self.box not in BOXES:
            raise ValueError(f"box: expected one of {', '.join(BOXES)}, got {self.box!r}")
        if self.batch_rays < 1:
            raise ValueError(f"batch_rays: must be >= 1, got {self.batch_rays}")
        if self.refine_iterations < 0:
            raise ValueError(f"refine_iterations: must be >= 0, got {self.refine_iterations}")
        if self.band_factor not in (0, 2, 4):
            raise ValueError(f"band_factor: must be 0 (no band), 2 or 4, got {self.band_factor}")
        if self.band_iterations < 0:
            raise ValueError(f"band_iterations: must be >= 0, got {self.band_iterations}")
        if not self.band_normal_blur > 0:
            raise ValueError(f"band_normal_blur: must be > 0, got {self.band_normal_blur}")
        if self.normal_filter_passes < 0:
            raise ValueError(f"normal_filter_passes: must be >= 0, got {self.normal_filter_passes}")
        for k in ("normal_filter_blur", "normal_filter_spread"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k}: must be > 0, got {getattr(self, k)}")
        if not 0 < self.normal_filter_range < 180:
            raise ValueError(f"normal_filter_range: expected degrees in (0, 180), got {self.normal_filter_range}")
        if self.refine_iterations > 0 and self.normal_grid_blur <= 0:
            raise ValueError("refine_iterations: needs normal_grid_blur > 0 (the grid it starts from)")
        if not self.normal_sigma_sat > 0:
            raise ValueError(f"normal_sigma_sat: must be > 0, got {self.normal_sigma_sat}")
        if self.tv_every < 1:
            raise ValueError(f"tv_every: must be >= 1, got {self.tv_every}")
        if not 0.0 <= self.plateau < 1.0:
            raise ValueError(f"plateau: must lie in [0, 1), got {self.plateau}")
        if self.plateau_window < 2:
            raise ValueError(f"plateau_window: must be >= 2, got {self.plateau_window}")
        if not self.step_scale > 0:
            raise ValueError(f"step_scale: must be > 0, got {self.step_scale}")
        if not self.sigma_init > 0:
            raise ValueError(f"sigma_init: must be > 0, got {self.sigma_init}")
        if not 0.0 <= self.hull_threshold < 1.0:
            raise ValueError(f"hull_threshold: must lie in [0, 1), got {self.hull_threshold}")
        if self.light_grid_res < 2:
            raise ValueError(f"light_grid_res: must be >= 2, got {self.light_grid_res}")
        if self.transport_res < 2:
            raise ValueError(f"transport_res: must be >= 2, got {self.transport_res}")
        if self.transport_directions < 1:
            raise ValueError(f"transport_directions: must be >= 1, got {self.transport_directions}")
        if self.shadow_refresh < 0:
            raise ValueError(f"shadow_refresh: must be >= 0, got {self.shadow_refresh}")
        for k in ("lr_sigma", "lr_albedo", "lr_roughness", "lr_light", "lr_normal", "lr_band",
                  "lr_decay_per_stage", "normal_grid_blur", "fixed_f0"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"{k}: must be >= 0, got {getattr(self, k)}")
        if not (0.0 <= self.normal_opacity < 1.0):
            raise ValueError(f"normal_opacity: must lie in [0, 1) (0: each sample's own normal), "
                             f"got {self.normal_opacity}")
        if len(self.background) != 3:
            raise ValueError(f"background: expected 3 values, got {self.background}")
        if self.light_init not in LIGHT_INITS:
            raise ValueError(f"light_init: expected one of {', '.join(LIGHT_INITS)}, got {self.light_init!r}")
        if self.sh_degree not in (0, 1, 2):
            raise ValueError(f"sh_degree: must be 0, 1 or 2, got {self.sh_degree}")
        bad = set(self.frozen) - _FROZEN_NAMES
        if bad:
            raise ValueError(f"frozen: unknown parameter(s) {sorted(bad)}")
        for k, v in dataclasses.asdict(self.weights).items():
            if not v >= 0:
                raise ValueError(f"weights.{k}: must be >= 0, got {v}")

    def to_dict(self) -> dict:
        """A JSON-serialisable dict (inverse: :meth:`from_dict`)."""
        d = dataclasses.asdict(self)
        for k in ("resolutions", "iterations", "background", "frozen"):
            d[k] = list(getattr(self, k))
        return d

    @classmethod
    def from_dict(cls, d: dict, base: "FitConfig | None" = None) -> "FitConfig":
        """A config from a dict of fields (e.g. JSON), every key and value checked.

        Keys left out keep the value of ``base`` (default: ``FitConfig()``); ``weights`` may
        be given in part.  Raises ``ValueError`` whose message starts with the offending key.
        """
        if not isinstance(d, dict):
            raise ValueError(f"fit config: expected an object of FitConfig fields, got {type(d).__name__}")
        base = base if base is not None else cls()
        kw = {}
        for key, value in d.items():
            if key not in _FIELD_TYPES:
                raise ValueError(f"{key}: unknown FitConfig field (known: {', '.join(_FIELD_TYPES)})")
            if key == "weights":
                if not isinstance(value, dict):
                    raise ValueError(f"weights: expected an object of loss weights, got {value!r}")
                w = dataclasses.asdict(base.weights)
                for wk, wv in value.items():
                    if wk not in w:
                        raise ValueError(f"weights.{wk}: unknown loss weight (known: {', '.join(w)})")
                    w[wk] = _check_value(f"weights.{wk}", float, wv)
                kw["weights"] = LossWeights(**w)
            else:
                kw[key] = _check_value(key, _FIELD_TYPES[key], value)
        return dataclasses.replace(base, **kw)

    def replace(self, **kw) -> "FitConfig":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **kw)


def _check_value(key: str, kind, value):
    """``value`` as the type ``kind`` of field ``key``; ``ValueError`` naming the key otherwise."""
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key}: expected an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value \
                or value in (float("inf"), float("-inf")):
            raise ValueError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"{key}: expected a string, got {value!r}")
        return value
    if kind in ("ints", "floats", "strs"):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key}: expected a list, got {value!r}")
        one = {"ints": int, "floats": float, "strs": str}[kind]
        return tuple(_check_value(f"{key}[{i}]", one, v) for i, v in enumerate(value))
    raise TypeError(kind)  # pragma: no cover  (a field added without a type below)


#: The type of each FitConfig field as :meth:`FitConfig.from_dict` checks it.
_FIELD_TYPES = {
    "preset": str, "resolutions": "ints", "box": str, "rays_in_support": bool, "iterations": "ints", "batch_rays": int,
    "lr_sigma": float, "lr_albedo": float, "lr_roughness": float, "lr_light": float,
    "lr_decay_per_stage": float, "step_scale": float, "sigma_init": float, "hull_threshold": float,
    "hull_carve": bool, "normal_grid_blur": float, "normal_sigma_sat": float,
    "refine_iterations": int, "band_factor": int, "band_iterations": int, "band_albedo": bool,
    "lr_band": float,
    "band_normal_blur": float, "normal_filter_passes": int, "normal_filter_blur": float,
    "normal_filter_spread": float, "normal_filter_range": float, "lr_normal": float, "normal_opacity": float, "specular": bool, "fixed_f0": float, "env_specular": bool,
    "light_grid_res": int, "shadow_refresh": int, "ambient_occlusion": bool,
    "interreflection": bool, "transport_directions": int, "transport_res": int, "background": "floats",
    "sh_degree": int, "fit_sun": bool, "fit_sun_distance": bool, "light_init": str, "albedo_shading_by_colour": bool, "weights": dict, "tv_every": int, "plateau": float,
    "plateau_window": int, "frozen": "strs",
}


# ------------------------------------------------------------------ presets ---
#: Every preset as a complete config: one row per FitConfig field, one column per preset
#: (``fast``, ``default``, ``quality``, ``baseline``, ``baseline-fast``).  ``weights`` rows are
#: LossWeights fields.
PRESET_TABLE = {
    # field                 fast            default            quality      baseline           baseline-fast
    "resolutions":          ((32, 64),      (32, 64, 128),     (32, 64, 128), (32, 64, 128), (32, 64)),
    "box":                  ("aspect",      "aspect",          "aspect", "cube", "cube"),
    "rays_in_support":      (True,          True,              True, False, False),
    "iterations":           ((100, 100),    (200, 250, 250),   (300, 400, 600), (200, 250, 250), (150, 150)),
    "batch_rays":           (4096,          8192,              16384, 8192, 4096),
    "lr_sigma":             (4.0,           4.0,               4.0, 4.0, 4.0),
    "lr_albedo":            (0.02,          0.02,              0.02, 0.02, 0.02),
    "lr_roughness":         (0.02,          0.02,              0.02, 0.02, 0.02),
    "lr_light":             (0.02,          0.02,              0.02, 0.02, 0.02),
    "lr_decay_per_stage":   (0.5,           0.5,               0.5, 0.5, 0.5),
    "step_scale":           (1.0,           1.0,               0.75, 0.75, 0.75),
    "sigma_init":           (40.0,          40.0,              40.0, 40.0, 40.0),
    "hull_threshold":       (0.5,           0.5,               0.5, 0.5, 0.5),
    "hull_carve":           (True,          True,              True, True, True),
    "normal_grid_blur":     (0.75,          0.75,              0.75, 0.75, 0.75),
    "normal_sigma_sat":     (20.0,          20.0,              20.0, 20.0, 20.0),
    "refine_iterations":    (0,             60,                150, 60, 0),
    "band_factor":          (0,             2,                 2, 0, 0),
    "band_iterations":      (100,           100,               100, 100, 100),
    "band_albedo":          (False,         False,             False, False, False),
    "lr_band":              (0.125,         0.125,             0.125, 0.125, 0.125),
    "band_normal_blur":     (0.75,          0.75,              0.75, 0.75, 0.75),
    "normal_filter_passes": (0,             8,                 8, 0, 0),
    "normal_filter_blur":   (0.4,           0.4,               0.4, 0.4, 0.4),
    "normal_filter_spread": (0.75,          0.75,              0.75, 0.75, 0.75),
    "normal_filter_range":  (15.0,          15.0,              15.0, 15.0, 15.0),
    "lr_normal":            (0.0,           0.0,               0.0, 0.0, 0.0),
    "normal_opacity":       (0.15,          0.15,              0.15, 0.0, 0.0),
    "specular":             (True,          True,              True, True, True),
    "fixed_f0":             (0.04,          0.04,              0.04, 0.04, 0.04),
    "env_specular":         (True,          True,              True, False, False),
    "light_grid_res":       (128,           128,               128, 128, 128),
    "shadow_refresh":       (100,           100,               100, 100, 100),
    "ambient_occlusion":    (False,         True,              True, False, False),
    "interreflection":      (False,         True,              True, False, False),
    "transport_directions": (32,            32,                32, 32, 32),
    "transport_res":        (128,           128,               128, 128, 128),
    "background":           ((1.0, 1.0, 1.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0)),
    "sh_degree":            (2,             2,                 2, 2, 2),
    "fit_sun":              (True,          True,              True, True, True),
    "fit_sun_distance":     (True,          True,              True, False, False),
    "light_init":           ("data",        "data",            "data", 'data', 'data'),
    "albedo_shading_by_colour": (True,      True,              True, False, False),
    "tv_every":             (4,             4,                 4, 4, 1),
    "plateau":              (0.0,           0.0,               0.0, 0.0, 0.0),
    "plateau_window":       (40,            40,                40, 40, 40),
    "frozen":               ((),            (),                (), (), ()),
    "weights.photometric":  (1.0,           1.0,               1.0, 1.0, 1.0),
    "weights.alpha":        (1.0,           1.0,               1.0, 1.0, 1.0),
    "weights.tv_sigma":     (1e-6,          1e-6,              1e-6, 1e-06, 1e-06),
    "weights.tv_albedo":    (1e-3,          1e-3,              1e-3, 0.001, 0.001),
    "weights.tv_albedo_l1": (0.0,           1.0,               1.0, 0.0, 0.0),
    "weights.tv_albedo_l1_sigma": (0.3,     0.3,               0.3, 0.0, 0.0),
    "weights.normal":       (1e-3,          1e-3,              1e-3, 0.001, 0.001),
    "weights.entropy":      (1e-3,          1e-3,              1e-3, 0.001, 0.001),
    "weights.normal_prior": (1.0,           1.0,               1.0, 1.0, 1.0),
    "weights.env_negativity": (1.0,         1.0,               1.0, 1.0, 1.0),
    "weights.env_directional": (0.02,       0.02,              0.02, 0.02, 0.02),
    "weights.env_gradient": (0.0,           0.0,               0.0, 0.02, 0.02),
    "weights.light_white":  (0.2,           0.2,               0.2, 0.2, 0.2),
    "weights.albedo_shading": (10.0,        10.0,              10.0, 0.0, 0.0),
    "weights.sun_near":     (0.0,           0.0,               0.0, 0.0, 0.0),
}

#: The last three columns: ``fine``, the name of the default with the sparse surface band from before
#: the band was part of the default (the same config), ``dense``, the default without the band, and
#: ``lean``, ``dense`` with half the rays per step and fewer steps (about the baseline's accuracy
#: in a third of the default's time).
_DENSE = {"band_factor": 0}
_LEAN = {"band_factor": 0, "batch_rays": 4096, "iterations": (150, 150, 200), "refine_iterations": 30,
         "ambient_occlusion": False, "interreflection": False, "weights.tv_albedo_l1_sigma": 0.0}
PRESET_TABLE = {k: v + (v[1], _DENSE.get(k, v[1]), _LEAN.get(k, v[1])) for k, v in PRESET_TABLE.items()}

_PURPOSE = {
    "fast": "previews and tests of the pipeline: two stages up to 64³, fewer rays per step, "
            "no shading-refinement stage",
    "default": "the preset the accuracy targets are stated for: 32³, 64³ and 128³ grids, then the "
               "sparse band (a 256³ lattice around the surface) and the shading refinement; shades with "
               "the field's ambient occlusion and one bounce of its own light",
    "quality": "as default with more iterations and rays per step and a longer refinement",
    "baseline": "the default schedule before the marches were clipped to the occupied cells and "
                "the stages shortened, kept as the reference of benchmarks/fit_speed.py",
    "baseline-fast": "the fast schedule of that time, the reference of the fast preset",
    "fine": "the same as default, whose last stages refine σ on a 256³ lattice stored only around "
            "the surface (the sparse band); the name is kept for scripts that ask for the band by it",
    "dense": "as default without the sparse band: 128³ grids only, about 0.6× the fit time and memory "
             "on spot, test PSNR 0.25–0.45 dB lower and normals up to 0.65° worse on spot, fandisk, primitives "
             "and cow",
    "lean": "as dense with 4096 rays per step, 150 steps at 32³ and 64³, 200 at 128³ and a 30-step "
            "refinement: about the accuracy of baseline (on spot, fandisk and primitives test PSNR "
            "-0.3 to +0.1 dB, normals at most 0.25° worse; better on cow, teapot and rocker-arm) in "
            "0.55-0.65× its time and a third of the default's; without the default's occlusion and "
            "one-bounce grids",
}


def _column(name: str) -> dict:
    col = PRESETS.index(name)
    d = {"preset": name, "weights": {}}
    for key, values in PRESET_TABLE.items():
        if key.startswith("weights."):
            d["weights"][key.split(".", 1)[1]] = values[col]
        else:
            d[key] = values[col]
    return d


def preset_differences(name: str) -> dict:
    """The fields (``weights.*`` for loss weights) where preset ``name`` differs from ``default``."""
    if name not in PRESETS:
        raise ValueError(f"preset: expected one of {', '.join(PRESETS)}, got {name!r}")
    col, ref = PRESETS.index(name), PRESETS.index("default")
    return {k: v[col] for k, v in PRESET_TABLE.items() if v[col] != v[ref]}


def _describe(name: str) -> str:
    diff = preset_differences(name)
    if not diff:
        return _PURPOSE[name] + "."
    return _PURPOSE[name] + "; differs from default in " + \
        ", ".join(f"{k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in diff.items())


#: One line per preset: its purpose, then exactly the fields that differ from ``default``.
PRESET_DESCRIPTIONS = {name: _describe(name) for name in PRESETS}


def preset(name: str = "default", **overrides) -> FitConfig:
    """The :class:`FitConfig` of preset ``name`` (a column of :data:`PRESET_TABLE`) with ``overrides``."""
    if name not in PRESETS:
        raise ValueError(f"preset: expected one of {', '.join(PRESETS)}, got {name!r}")
    cfg = FitConfig(**_column(name))
    return cfg.replace(**overrides) if overrides else cfg
