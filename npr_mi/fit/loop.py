"""The fit loop: coarse-to-fine stages of Adam steps by inverse volume rendering, checkpointed.

Per stage ``s`` of :attr:`FitConfig.resolutions` (:func:`begin_stage`):

1. grids at resolution ``R_s`` (stage 0: σ from the visual hull of the masks, albedo
   0.5; later stages: the previous stage resampled with ``dr.resample``), held by one
   :class:`~npr_mi.field.grid.Field` whose grids are bound to the optimiser's tensors;
2. shadow grids from the current σ (refreshed every ``shadow_refresh`` steps), and with
   ``ambient_occlusion`` / ``interreflection`` the occlusion and one-bounce grids of
   :mod:`npr_mi.field.transport` (at the start of the stages coarser than ``transport_res`` and
   of the band, and halfway through the refinement);
3. ``iterations[s]`` calls of :func:`step` (fewer once the loss is flat, with
   :attr:`FitConfig.plateau` set, see :func:`plateaued`): ``batch_rays`` random training rays (seeded
   by ``(seed, stage, step)``) rendered with the ``field_fit`` integrator (primal), the
   ray losses of :mod:`npr_mi.fit.losses` on their colours/opacities, the ray adjoints
   back-propagated by radiative backpropagation, the grid regularisers, one Adam step
   and the projection of the parameters onto their ranges.  Both marches visit only the
   samples of a ray that can meet density (``FieldFitIntegrator.set_support``: the cells
   around the hull carve, or around σ's non-zero texels when σ is fixed), in order of
   the rays' sample counts (the primal by the length of that range, the adjoint by the
   samples the primal evaluated before its transmittance fell below ε, so that a SIMD
   packet holds rays that stop together: 1.3× faster on spot), and the total variation
   sums only the voxel pairs touching those texels — the same values and σ gradients as
   over the whole chord and grid.  The steps run with local gradient reductions
   (:func:`npr_mi.jit.local_scatter_reductions`), so that every grid stage marches with the
   same two compiled kernels.  In the grid stages of at most :data:`FREEZE_MAX_CELLS` cells,
   whose steps are short, a step from the second on replays the kernels recorded
   (:func:`drjit.freeze`) instead of tracing them anew in Python;
4. a checkpoint (atomic) of the stage result.

After the grid stages, the band stage (``band_factor`` > 0, as in the default preset;
``band_iterations`` steps) refines σ (and with ``band_albedo`` the albedo) on a lattice
``band_factor`` times finer, stored only in
the bricks around the occupied shell (:mod:`npr_mi.field.band`; the dense σ stays fixed and
answers elsewhere, the dense albedo goes on being fitted unless the band holds one): the
band's σ is a residual on the dense σ that starts at 0 (so the stage starts from exactly the
last grid stage's field), marched with the dense grid's step and learnt at its own rate
(``lr_band``); the copies of a texel in neighbouring bricks share one gradient
(:func:`~npr_mi.field.band.consolidate`), σ is carved by the hull at the fine lattice, and TV
acts on the pairs inside bricks; its marches (and the refinement's) visit the cells where σ can
be non-zero — around the dense σ's texels and the band's lattice points inside the carve
(:func:`band_support`), not every cell a brick overlaps.  Then an optional shading-refinement stage
(``refine_iterations``) freezes σ and shades with the field's normal grid (the band's own
normals in its bricks; every normal grid a fit derives from σ is
:func:`~npr_mi.fit.params.normal_grid`, by default crease-preserving: a light blur, then
``normal_filter_passes`` passes of a bilateral filter).  Learning rates are multiplied by
``lr_decay_per_stage`` at each grid stage; Adam state is reset at every stage, so a
resumed fit replays exactly the same steps as an uninterrupted one.

Reproducibility: with one Dr.Jit thread (``dr.set_thread_count(1)``) a fit with the
same data, config and seed is bit-identical from run to run (and a resumed fit equals
an uninterrupted one bit for bit).  With several threads the gradient scatters are
float atomics whose summation order varies, so parameters and metrics agree only
within a tolerance (about 1e-3 relative on the grids of the tests).
"""
from __future__ import annotations

import hashlib
import math
import os
import time
from dataclasses import dataclass, fields
from dataclasses import field as dataclass_field
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.band import consolidate
from ..field.grid import SIGMA_MAX, Field, clamp_sigma
from ..field.normals import normal_blur_voxels
from ..field.occupancy import max_pool, rays_meeting_cells, sample_support
from ..field.shading_model import ShadingModel, shading_normal_opacity
from ..jit import Frozen, constants, local_scatter_reductions, order_by_count, upload as upload_array
from ..shading.lights import SUN_NEAR_MAX
from ..utils import grid_text, note, progress
from . import losses
from .checkpoint import checkpoint_path, load_checkpoint, remove_stale_temporaries, save_checkpoint
from .config import FitConfig, preset as make_preset
from .data import FitData, Rays, fit_data
from .hull import density_scale, hull_mask, visual_hull, world_config
from .params import (band_base, band_normals, band_of, init_band, initial_params, normal_grid, result_field,
                     stage_shape, stage_field, upload, upsample)


@dataclass
class FitResult:
    """Outcome of :func:`fit_field`.

    Attributes
    ----------
    field : Field
        The fitted grids; ``meta`` holds the config, lights, environment and stats.
    model : ShadingModel
        ``ShadingModel.from_field(field)``, made on first use: the shading state the field carries
        (renders the fit).
    params : dict
        Final parameters as numpy arrays (grids ``(Z, Y, X, C)``).
    stats : list of dict
        Per stage: ``stage, resolution, iterations`` (steps run), ``planned`` (the stage's
        ``iterations``; more when :attr:`FitConfig.plateau` stopped it), ``seconds, kind, loss``
        (mean of the last 20 steps), ``loss_first`` (first step), ``psnr`` (training PSNR of the last 20 steps).
    """

    field: Field
    params: dict
    stats: list
    _model: ShadingModel | None = dataclass_field(default=None, repr=False)

    @property
    def model(self) -> ShadingModel:
        # built on first use: its light grids cost a march the fit's caller may not need
        if self._model is None:
            self._model = ShadingModel.from_field(self.field)
        return self._model


# ----------------------------------------------------------------- model ---
def _model_for(data: FitData, cfg: FitConfig, field: Field, specular: bool | None = None) -> ShadingModel:
    spec = cfg.specular and not data.diffuse_only if specular is None else specular
    m = ShadingModel(field, data.lights, specular=spec, f0=cfg.fixed_f0, sh_degree=cfg.sh_degree,
                     fit_sun=cfg.fit_sun, background=cfg.background, sun_distance=cfg.fit_sun_distance)
    m.ambient_occlusion = bool(cfg.ambient_occlusion)
    m.interreflection = bool(cfg.interreflection)
    m.transport_directions = int(cfg.transport_directions)
    m.transport_res = int(cfg.transport_res)
    m.normal_opacity = shading_normal_opacity(cfg)
    m.env_specular = bool(cfg.env_specular)
    return m


# ----------------------------------------------------------------- stage ---
@dataclass
class Stage:
    """What the steps of one stage share (built by :func:`begin_stage`)."""

    index: int
    resolution: int
    refine: bool
    iterations: int
    model: ShadingModel
    integrator: object
    opt: object
    fixed: dict
    carve: object
    normal_ref: object
    cfg: FitConfig
    rays: Rays
    seed: int
    support: object = None
    """Cells where σ may be non-zero from the second step on (the carve mask's
    :func:`~npr_mi.field.occupancy.sample_support`; see :func:`step`), or ``None`` when the
    support set at the stage start stays."""
    pool: object = None
    """Indices of the rays a batch is drawn from (:func:`rays_meeting`); ``None``: all."""
    support_sort: bool = True
    """March the rays of a batch in order of their sample count."""
    tv_pairs: object = None
    """:func:`~npr_mi.fit.losses.tv_pairs` of the stage (``None``: the whole grids)."""
    surface: object = None
    """Surface voxels of the stage's start σ for ``weights.albedo_shading`` with unknown lights
    (``index``, world points ``p``, normals ``n``, ``weight`` as Dr.Jit arrays; see
    :func:`~npr_mi.fit.losses.surface_voxels`), or ``None``."""
    band: object = None
    """Bookkeeping of the band's atlases that the steps update (:class:`~npr_mi.field.band.Band`): ``owner``
    (``mi.Int32``) and ``fixed`` (``mi.Bool``) per atlas texel for :func:`~npr_mi.field.band.consolidate`,
    ``carve`` (``mi.Float`` per texel: 0 outside the hull), ``pairs`` (the atlas's TV pairs) and,
    in the band stage, ``base`` (the dense σ at each texel, see :func:`~npr_mi.fit.params.band_base`);
    ``None`` when no atlas is fitted (no band, or a refinement with σ's residual fixed)."""
    kind: str = "grid"
    """``grid``, ``band`` or ``refine``."""
    bounce_midway: bool = False
    """Refresh the transport grids halfway through the stage (a refinement that fits the albedo
    with the bounce on: the light that bounces off the albedo moves with it)."""
    freeze: bool = False
    """Replay the steps after the first as frozen functions (:func:`_frozen_step`)."""
    frozen: object = None
    """The two frozen steps (with and without TV), made at the stage's second step."""
    density_scale: float = 1.0
    """``k`` of the data's box (:func:`~npr_mi.fit.hull.density_scale`): σ's gradient reaches
    Adam times ``k`` (the gradient of σ in reference units), so that Adam's ε acts alike at
    every scale."""

    @property
    def fits_sigma(self) -> bool:
        return "sigma" in self.opt.keys()

    def params_numpy(self, like: dict) -> dict:
        """The current parameters as numpy arrays shaped as in ``like`` (the band's layout as is)."""
        return {k: (np.array(self.opt[k] if k in self.opt else self.fixed[k], np.float32).reshape(like[k].shape)
                    if (k in self.opt or k in self.fixed) else like[k]) for k in like}


_LR = {"sigma": "lr_sigma", "albedo": "lr_albedo", "roughness": "lr_roughness", "env": "lr_light",
       "sun_dir": "lr_light", "sun_E": "lr_light", "sun_near": "lr_light", "normal": "lr_normal", "band_sigma": "lr_band",
       "band_albedo": "lr_albedo", "band_normal": "lr_normal"}

#: Band arrays that are layout, not parameters.
_BAND_LAYOUT = ("band_index", "band_shape")


def stage_kinds(cfg: FitConfig) -> list[str]:
    """The kind of each stage of a fit: ``grid`` per resolution, ``band`` (``band_factor`` > 0),
    ``refine`` (``refine_iterations`` > 0)."""
    return (["grid"] * len(cfg.resolutions) + (["band"] if cfg.band_factor > 0 else [])
            + (["refine"] if cfg.refine_iterations > 0 else []))


def begin_stage(index: int, params: dict, data: FitData, cfg: FitConfig, model: ShadingModel,
                integrator, rays: Rays, hull, seed: int) -> tuple[Stage, dict]:
    """Grids at the stage's resolution, a fresh Adam, bound parameters, carve mask, shadows.

    ``cfg`` states densities in reference units (:mod:`npr_mi.field.units`); the stage
    (and its :attr:`Stage.cfg`, read by :func:`step`) uses them in world units of the
    data's box (:func:`~npr_mi.fit.hull.world_config`): σ's learning rate and saturation
    times ``k``, its TV weight over ``k²``, and σ's gradient handed to Adam times ``k``
    (:attr:`Stage.density_scale`) — together exactly Adam on σ in reference units, so a
    scene scaled by ``s`` takes the same steps.
    """
    k_density = density_scale(data.bbox_min, data.bbox_max)
    cfg = world_config(cfg, data.bbox_min, data.bbox_max)
    n_grid = len(cfg.resolutions)
    kind = stage_kinds(cfg)[index]
    refine, in_band = kind == "refine", kind == "band"
    R = cfg.resolutions[min(index, n_grid - 1)]
    shape = stage_shape(data, R)  # R voxels along the box's largest side, cubic voxels
    params = upsample(params, shape)
    decay = cfg.lr_decay_per_stage ** min(index, n_grid - 1)
    if in_band and "band_index" not in params:
        params.update(init_band(params, data, cfg))
    normal0 = None
    if refine:
        if "band_index" in params and "band_normal" not in params:
            params["band_normal"] = band_normals(params, data, cfg)
        normal0 = normal_grid(params["sigma"][..., 0], cfg, cfg.normal_grid_blur, cfg.normal_sigma_sat)
        if "normal" not in params:
            params["normal"] = normal0
    model.field = stage_field(data, params)
    model.use_normal_grid = refine
    frozen = set(cfg.frozen)
    opt = mi.ad.Adam(lr=1.0)
    fixed = {}
    for k, v in params.items():
        if k in _BAND_LAYOUT:
            continue
        group = "sun" if k.startswith("sun") else (k[5:] if k.startswith("band_") else k)
        t = clamp_sigma(upload(v)) if k == "sigma" else upload(v)
        if group in frozen or (refine and group == "sigma") or (group == "normal" and cfg.lr_normal <= 0) \
                or (in_band and (k == "sigma" or (k == "albedo" and "band_albedo" in params))):
            # the band refines σ (and the albedo where it holds one); the dense grid stays
            fixed[k] = t
        else:
            opt[k] = t
            opt.set_learning_rate({k: getattr(cfg, _LR[k]) * (1.0 if k == "band_sigma" else decay)})
    # σ went through the field's sanitiser above and after every step (projection)
    model.set_params({**fixed, **{k: opt[k] for k in opt.keys()}}, sanitized=True)
    carve = None
    dense_texels = sigma_texels = params["sigma"][..., 0] > 0
    support = None
    band = None
    band_cells = None  # cells where σ's residual in the band can make σ non-zero
    if "band_index" in params:  # σ may be non-zero in the band's bricks too
        layout = band_of(params)
        fits_atlas = any(k.startswith("band_") for k in opt.keys())
        grows = "band_sigma" in opt.keys() or "sigma" not in layout.grids  # the residual may grow in the carve
        fine = None  # the hull carve on the band's lattice, as wide in the world as the grid stages' 2 voxels
        if hull is not None and (fits_atlas or grows):
            fine = hull_mask(hull, layout.shape, dilate=2 * max(1, layout.shape[0] // shape[0]))
        if fits_atlas:  # steps update an atlas: their bookkeeping
            band = _band_bookkeeping(layout, fine, band_base(params, data) if in_band else None)
        sigma_texels = sigma_texels | layout.cell_mask(sigma_texels.shape)
        if grows:
            band_cells = band_support(layout, fine, shape)
        else:  # σ fixed: σ = clamp(dense + residual) is 0 away from the dense σ and the positive residual
            band_cells = band_support(layout, layout.to_dense("sigma", np.zeros(layout.shape, np.float32)) > 0,
                                      shape)
    if in_band:  # σ may grow in the band's bricks only (the dense σ is fixed)
        stage_support = sample_support(dense_texels) | band_cells
    elif hull is not None and "sigma" in opt.keys():
        carve_np = hull_mask(hull, shape, dilate=2)
        carve = upload_array(carve_np[..., None], mi.TensorXf)
        # σ lives in the carve after the first projection; before it, also where the
        # resampled previous stage left density
        stage_support = sample_support(carve_np | sigma_texels)
        support = sample_support(carve_np)
    elif "sigma" not in opt.keys():  # σ fixed: zero wherever its texels are
        stage_support = (sample_support(sigma_texels) if band_cells is None
                         else sample_support(dense_texels) | band_cells)
    else:  # σ free everywhere
        stage_support = None
    integrator.set_support(stage_support)
    pool = None
    if cfg.rays_in_support and stage_support is not None:
        # the support from the second step on: σ outside the carve is projected to 0 by the first
        # step, so a ray that meets only there changes nothing the fit keeps
        m = stage_support if support is None else support
        key = (m.shape, hashlib.sha1(np.packbits(m).tobytes()).hexdigest())
        if rays.pool_cache.get("key") != key:  # the refinement shares the band stage's support
            rays.pool_cache = {"key": key, "pool": rays_meeting(rays, m, data.bbox_min, data.bbox_max)}
        pool = rays.pool_cache["pool"]
    n_it = (cfg.refine_iterations if refine else cfg.band_iterations if in_band
            else cfg.iterations[index])
    # the transport grids (occlusion, bounce) at the start of the cheap coarse stages and of
    # the band; the last dense stage keeps the coarser stage's, and a refinement that fits the
    # albedo makes its own halfway (see step)
    midway = refine and model.interreflection and "albedo" in opt.keys() and n_it >= 2
    fresh = (in_band or (not refine and R < cfg.transport_res) or (refine and not midway)
             or not ({"ao", "indirect"} & set(model.shadow)))
    model.refresh_shadows(cfg.light_grid_res, transport=fresh)
    normal_ref = None
    if "normal" in opt.keys() and cfg.weights.normal_prior > 0:
        normal_ref = upload_array(normal0, mi.TensorXf)
    # TV over the pairs that can differ: those touching a texel that may hold density
    # (exact for σ, zero elsewhere; albedo and roughness matter only there)
    pairs = None
    if carve is not None:
        pairs = losses.tv_pairs(carve_np | sigma_texels)
    elif "sigma" not in opt.keys():
        pairs = losses.tv_pairs(sample_support(sigma_texels))
    surface = None
    if cfg.weights.albedo_shading > 0 and "albedo" in opt.keys() and model.unknown_lights:
        surface = _surface(params["sigma"][..., 0], data, cfg, R)
    return Stage(index, R, refine, n_it, model, integrator, opt, fixed, carve, normal_ref, cfg,
                 rays, seed, support=support, tv_pairs=pairs, surface=surface, band=band, kind=kind,
                 density_scale=k_density, pool=pool, bounce_midway=midway), params


def rays_meeting(rays: Rays, support, bbox_min, bbox_max) -> np.ndarray | None:
    """Indices of the training rays that can meet density in a stage: those through a cell of
    ``support`` (cells outside of which σ is zero from the stage's second step on; tested
    conservatively by :func:`~npr_mi.field.occupancy.rays_meeting_cells`), or with a non-zero
    target alpha; ``None`` when that is every ray.

    Any other ray meets no density from the second step on (at the first, only density that
    step's projection sets to 0), and its target is the background: its loss and gradients change
    nothing the fit keeps, and a batch drawn among the other rays alone spends every ray on the
    object or near it.
    """
    if support is None:
        return None
    keep = np.asarray(rays.alpha > 0)
    keep |= rays_meeting_cells(support, bbox_min, bbox_max, rays.o, rays.d, factor=1)
    return None if keep.all() or not keep.any() else np.flatnonzero(keep)


def band_support(band, fine, coarse_shape) -> np.ndarray:
    """Cells of the dense ``coarse_shape`` grid where σ's residual in ``band`` can make σ non-zero.

    The residual lives on the band's lattice points, and can be positive only where ``fine``
    (a mask of the band's lattice) says: inside the hull carve while it is fitted, where it is
    positive once σ is fixed; ``None``: anywhere.  The cells are those whose fine cells a
    trilinear lookup of such a point reaches (:func:`~npr_mi.field.occupancy.sample_support`
    on the fine lattice), gathered onto the dense cells they lie in; elsewhere σ =
    clamp(dense σ + residual) is the dense σ or 0.  Without ``fine``, or on a lattice that
    does not divide into the dense cells, every cell a brick overlaps.  Tighter than the
    bricks: a brick reaches up to a brick's width beyond the surface, and a ray marched from
    there spends its first samples in empty space.
    """
    shape = tuple(int(n) for n in coarse_shape)
    f = band.shape[0] // shape[0]
    if fine is None or fine.shape != tuple(band.shape) or tuple(n * f for n in shape) != tuple(band.shape):
        return sample_support(band.cell_mask(shape))
    held = np.zeros(int(np.prod(band.shape)), bool)
    held[band.lattice_index()[band.owned()]] = True
    return max_pool(sample_support(held.reshape(band.shape) & fine), f)


def _band_bookkeeping(band, fine=None, base=None) -> dict:
    """Per-texel arrays of the band's atlases the steps need (see :attr:`Stage.band`); ``base``:
    the dense σ at the texels' lattice points (:func:`~npr_mi.fit.params.band_base`), which σ's
    residual may not take below 0.  ``fine`` is the hull carve on the band's lattice (``None``:
    no carve), dilated by the world width of the grid stages' 2-voxel dilation (a tighter carve
    would erase density the grid stages put there, and the fit with it)."""
    owner = band.owner()
    lattice = band.lattice_index()
    carve = np.ones(owner.size, np.float32)
    if fine is not None:
        carve = np.where(owner >= 0, fine.ravel()[lattice], 1.0).astype(np.float32)  # copies as owners
    out = {"owner": upload_array(np.where(owner < 0, 0, owner), mi.Int32, np.int32),
           "fixed": upload_array(owner < 0, mi.Bool, bool), "carve": upload_array(carve),
           "pairs": band.tv_pairs()}
    if base is not None:
        out["base"] = upload_array(base)
    return out


def _surface(sigma: np.ndarray, data: FitData, cfg: FitConfig, R: int) -> dict | None:
    """:func:`~npr_mi.fit.losses.surface_voxels` of ``sigma`` as Dr.Jit arrays with world points."""
    sv = losses.surface_voxels(sigma, normal_blur_voxels(cfg.normal_grid_blur, R), cfg.normal_sigma_sat)
    if len(sv["index"]) < 16:
        return None
    lo = np.asarray(data.bbox_min, np.float64)
    ext = np.asarray(data.bbox_max, np.float64) - lo
    p = lo + (sv["ijk"] + 0.5) / np.array(sigma.shape[::-1], np.float64) * ext  # ijk: (x, y, z)
    return {"index": upload_array(sv["index"], mi.UInt32, np.uint32), "p": upload_array(p, mi.Point3f),
            "n": upload_array(sv["normal"], mi.Vector3f), "weight": upload_array(sv["weight"], mi.Float)}


def step(st: Stage, it: int) -> tuple:
    """Step ``it`` of stage ``st``: one batch, the losses, radiative backpropagation, Adam, projection.

    Nothing in a step reads the device back (the rays are ordered by sample count on the
    device too), so the host traces the next kernels while the last ones still run.

    The batch is drawn, and the shadow grids and the support set are refreshed, in Python;
    the rest (:func:`_step_on_device`) is traced at step 0 and, with :attr:`Stage.freeze`,
    replayed from then on without tracing (:func:`_frozen_step`): the same kernels on the
    same inputs, so one-thread fits stay bit-identical with or without it.

    Returns
    -------
    loss : mi.Float
        The ray loss of the batch (photometric, alpha and entropy terms, weighted), one
        scheduled value: reading it waits for the step's kernels.
    mse : mi.Float
        Mean squared colour error of the batch (for the training PSNR), likewise.
    """
    cfg, model = st.cfg, st.model
    B = int(cfg.batch_rays)
    idx, jit = st.rays.draw(st.seed, st.index, it, B, pool=st.pool)
    o, d, target, alpha = st.rays.batch(idx)
    jitter = upload_array(jit)
    if st.fits_sigma and it > 0 and cfg.shadow_refresh > 0 and it % cfg.shadow_refresh == 0:
        model.refresh_shadows(cfg.light_grid_res, transport=False)  # transport: see begin_stage
    elif st.bounce_midway and it == st.iterations // 2:
        model.refresh_shadows(cfg.light_grid_res)
    if it == 1 and st.support is not None:  # σ projected into the carve by step 0
        st.integrator.set_support(st.support)
    tv = it % cfg.tv_every == 0
    if st.freeze and it > 0:  # step 0 is traced: it makes the tables that later steps read (jit.constant)
        return _frozen_step(st, tv)(o, d, target, alpha, jitter)
    return _step_on_device(st, o, d, target, alpha, jitter, tv)


def _frozen_step(st: Stage, tv: bool):
    """The stage's :func:`_step_on_device` with (``tv=True``) or without TV, frozen
    (:class:`npr_mi.jit.Frozen`: :func:`drjit.freeze`, garbage collection paused in its calls).

    Its inputs are the batch and, through ``state_fn``, every Dr.Jit array the step reads or
    replaces (:func:`_step_state`); a step then replays the recorded kernels instead of
    tracing them.  The stage object itself is no input, so what it holds in Python (the
    frozen functions among it) stays out of the recordings' keys.  Every input is opaque
    (``auto_opaque=False``): one recording per variant and stage, where inputs that are
    literals at the first call and change later would cost a second one.
    """
    if st.frozen is None:
        st.frozen = {v: Frozen(lambda *a, v=v: _step_on_device(st, *a, v),
                               state_fn=lambda *a: _step_state(st), warn_after=4, auto_opaque=False)
                     for v in (False, True)}
    return st.frozen[tv]


def _step_state(st: Stage) -> tuple:
    """What a frozen step reads and writes besides its batch: the stage's arrays, the model's, the
    field's and the integrator's attributes, and the tables of :func:`npr_mi.jit.constant`."""
    own = {f.name: getattr(st, f.name) for f in fields(st) if f.name not in _NOT_STATE}
    return own, vars(st.model), vars(st.model.field), vars(st.integrator), constants()


#: Stage attributes that are no state of a frozen step (objects traversed on their own, Python only).
_NOT_STATE = ("frozen", "model", "integrator", "rays", "cfg")


def _step_on_device(st: Stage, o, d, target, alpha, jitter, tv: bool) -> tuple:
    """The part of :func:`step` that only launches kernels: the batch ``(o, d, target, alpha,
    jitter)`` in, the scheduled ``(loss, mse)`` out; TV terms when ``tv``."""
    cfg, w, opt, model = st.cfg, st.cfg.weights, st.opt, st.model
    B = int(cfg.batch_rays)
    if dr.flag(dr.JitFlag.FreezingScope):
        # a frozen function receives its inputs as new variables: textures bound to the
        # parameters outside would no longer carry their gradients, so bind them here
        model.set_params({k: opt[k] for k in opt.keys()}, sanitized=True)
    # primal march over the samples that can hold density, then the loss on the ray
    # values and its adjoints δL, δA
    with dr.suspend_grad():
        k_range = st.integrator.sample_range(o, d, jitter)
        if st.support_sort:
            # rays in order of their sample count: the SIMD packets of the march then hold
            # rays of similar length (a packet runs as long as its longest ray)
            perm = order_by_count(k_range[1] - k_range[0])
            o, d, target, alpha, jitter = (dr.gather(type(v), v, perm) for v in (o, d, target, alpha, jitter))
            k_range = tuple(dr.gather(mi.Float, k, perm) for k in k_range)
        dr.eval(k_range)
        L, A, k_end = st.integrator.march(dr.ADMode.Primal, o, d, jitter, k_range=k_range,
                                          return_end=True)
        dr.eval(L, A, k_end)
    dr.enable_grad(L, A)
    loss = w.photometric * losses.photometric_l1(L, target)
    if w.alpha > 0:
        loss += w.alpha * losses.alpha_l1(A, alpha)
    if w.entropy > 0:
        loss += w.entropy * losses.opacity_entropy(A)
    mse = dr.mean(dr.sum(dr.square(dr.detach(L) - target)) / 3.0)
    dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)  # every ray term may be 0
    δL, δA = dr.grad(L), dr.grad(A)
    dr.disable_grad(L, A)
    δN = mi.Float(w.normal / B) if w.normal > 0 else None
    if w.photometric > 0 or w.alpha > 0 or w.entropy > 0 or δN is not None:  # else no ray gradient
        # the adjoint march visits exactly the primal's samples: rays in order of how many
        # the primal evaluated, so that a SIMD packet holds rays that stop together
        k_lo = k_range[0]
        perm = order_by_count(k_end - k_lo)
        o, d, jitter, δL, δA, L, A, k_lo, k_end = (dr.gather(type(v), v, perm) for v in
                                                    (o, d, jitter, δL, δA, L, A, k_lo, k_end))
        st.integrator.march(dr.ADMode.Backward, o, d, jitter, δL=δL, δA=δA, L_total=L, A_total=A,
                            δN=δN, k_range=(k_lo, k_end))
    # grid regularisers (total variation every tv_every-th step with tv_every× the weight)
    reg = []
    if tv:
        if w.tv_sigma > 0 and "sigma" in opt:
            reg.append((cfg.tv_every * w.tv_sigma) * losses.total_variation(opt["sigma"], st.tv_pairs))
        if w.tv_albedo > 0 and "albedo" in opt:
            reg.append((cfg.tv_every * w.tv_albedo) * losses.total_variation(opt["albedo"], st.tv_pairs))
        for k, wk in (("band_sigma", w.tv_sigma), ("band_albedo", w.tv_albedo)):
            if wk > 0 and k in opt:
                reg.append((cfg.tv_every * wk) * losses.total_variation(opt[k], st.band["pairs"]))
        # the L1 albedo prior: ``tv_albedo_l1`` where no density is fitted (the refinement),
        # ``tv_albedo_l1_sigma`` beside σ (grid stages, band), each scaled to its grid's resolution
        w_l1 = (w.tv_albedo_l1_sigma if any(k in opt for k in ("sigma", "band_sigma"))
                else w.tv_albedo_l1)
        if w_l1 > 0:
            for k in ("albedo", "band_albedo"):
                if k in opt:
                    # the grid's largest side (the band's lattice: band_factor× the last grid stage's)
                    res = (cfg.resolutions[-1] * cfg.band_factor if k.startswith("band_")
                           else max(opt[k].shape[:3]))
                    pairs = st.band["pairs"] if k.startswith("band_") else st.tv_pairs
                    reg.append(dr.opaque(mi.Float, cfg.tv_every * w_l1 * res / losses.TV_L1_RES)
                               * losses.total_variation(opt[k], pairs, eps=losses.TV_L1_EPS))
        if st.surface is not None:
            sf = st.surface
            with dr.suspend_grad():
                sY = losses.luminance(model.diffuse_light(sf["p"], sf["n"]))
                dr.eval(sY)
            reg.append((cfg.tv_every * w.albedo_shading)
                       * losses.albedo_shading_slope(opt["albedo"], sf["index"], sY, sf["weight"],
                                                    by_colour=cfg.albedo_shading_by_colour))
    if st.normal_ref is not None:
        reg.append(w.normal_prior * losses.normal_prior(opt["normal"], st.normal_ref))
    if "env" in opt:  # unknown lights: the environment emits, directional light goes to the sun, grey
        if w.env_negativity > 0:
            reg.append(w.env_negativity * losses.env_negativity(opt["env"], model.sh_degree))
        if model.fit_sun:  # a sun's lobe fills bands 1 and 2, a sky's gradient band 1
            for wb, band in ((w.env_gradient, 1), (w.env_directional, 2)):
                if wb > 0 and model.sh_degree >= band:
                    reg.append(wb * losses.env_directional(opt["env"], model.sh_degree, bands=(band,)))
        if w.sun_near > 0 and "sun_near" in opt:  # a sun at infinity unless the images say otherwise
            reg.append(w.sun_near * dr.sum(dr.square(opt["sun_near"])))
        if w.light_white > 0:
            sun_E = opt["sun_E"] if "sun_E" in opt else st.fixed.get("sun_E")
            reg.append(w.light_white * losses.light_white_balance(opt["env"], sun_E))
    if reg:
        total = reg[0]
        for r in reg[1:]:
            total = total + r
        dr.backward(total)
    for k in opt.keys():
        g = dr.grad(opt[k])
        if k in ("sigma", "band_sigma") and st.density_scale != 1.0:  # d/dσ_ref = k · d/dσ_world
            g = g * st.density_scale
        g = dr.select(dr.isfinite(g), g, 0.0)
        if k.startswith("band_"):  # a texel's copies share one gradient; fixed texels none
            g = consolidate(g.array if hasattr(g, "array") else g, st.band["owner"], st.band["fixed"])
            g = mi.TensorXf(g, opt[k].shape)
        dr.set_grad(opt[k], g)
    opt.step()
    # projection onto the parameter ranges (σ: the field's sanitiser, then the hull carve)
    if "sigma" in opt:
        s_new = clamp_sigma(opt["sigma"])
        opt["sigma"] = s_new * st.carve if st.carve is not None else s_new
    if "band_sigma" in opt:  # σ's residual r: the sum σ_dense + r in [0, SIGMA_MAX], 0 outside the hull
        r, shape = opt["band_sigma"].array, opt["band_sigma"].shape
        base = st.band["base"]
        r = dr.clip(r, -base, SIGMA_MAX - base)
        opt["band_sigma"] = mi.TensorXf(dr.select(st.band["carve"] > 0.0, r, -base), shape)
    for k in ("albedo", "roughness", "band_albedo"):
        if k in opt:
            opt[k] = dr.clip(opt[k], 0.0, 1.0)
    if "normal" in opt:
        opt["normal"] = dr.clip(opt["normal"], -1.0, 1.0)
    if "sun_E" in opt:  # an irradiance; a unit sun direction (Adam's steps stay angular)
        opt["sun_E"] = dr.fmax(opt["sun_E"], 0.0)
    if "sun_near" in opt:  # the sun's nearness R / d (0: at infinity)
        opt["sun_near"] = dr.clip(opt["sun_near"], 0.0, SUN_NEAR_MAX)
    if "sun_dir" in opt:
        v = opt["sun_dir"]
        opt["sun_dir"] = v * dr.rsqrt(dr.fmax(dr.sum(v * v), 1e-12))
    model.set_params({k: opt[k] for k in opt.keys()}, sanitized=True)
    out = dr.detach(loss), dr.detach(mse)
    dr.schedule(out)
    return out


#: Largest dense grid (cells) whose stage replays frozen steps with ``fit_field(freeze='auto')``.
#: Measured on spot, 2 CPU cores, ms per step traced → frozen: 32³ 10.2 → 8.5 (``fast``),
#: 64³ 34.9 → 32.5; at 128³ and in the band stage the steps are kernel-bound (76 → 78 ms,
#: band stage +0.3 to +1.7 s of 26–30 s with its recordings), so larger stages trace.
FREEZE_MAX_CELLS = 64 ** 3

#: Steps between two reads of the fit's losses (each read waits for the device).
READ_EVERY = 10


def plateaued(losses_: list, rel: float, window: int) -> bool:
    """True once the loss has flattened (:attr:`FitConfig.plateau`).

    Parameters
    ----------
    losses_ : list of float
        The stage's losses so far, one per step.
    rel : float
        Relative improvement below which the loss counts as flat (0: never).
    window : int
        Steps per window: the mean of the last ``window`` losses is compared with the mean
        of the ``window`` before them.
    """
    if rel <= 0 or len(losses_) < 2 * window:
        return False
    before = float(np.mean(losses_[-2 * window:-window]))
    last = float(np.mean(losses_[-window:]))
    return bool(np.isfinite(before) and np.isfinite(last) and before - last < rel * abs(last))


# ------------------------------------------------------------------- fit ---
def fit_field(data: FitData, config: FitConfig | None = None, seed: int = 0,
              checkpoint: str | os.PathLike | None = None, resume: bool = False,
              specular: bool | None = None, callback=None, stop_after_stage: int | None = None,
              desc: str = "fit", freeze: bool | str = "auto") -> FitResult:
    """Fit a field to ``data`` (see the module docstring for the stages).

    Reproducible: with ``dr.set_thread_count(1)`` the same data, config and seed give a
    bit-identical field (resumed or not); with several threads the float-atomic gradient
    scatters make parameters and metrics agree only within a tolerance.

    Parameters
    ----------
    data : FitData
    config : FitConfig, optional
        Defaults to ``FitConfig()`` (the ``default`` preset).
    seed : int
        Seed of the ray batches and jitter.
    checkpoint : path, optional
        Checkpoint file written (atomically) after each stage.
    resume : bool
        Continue from ``checkpoint`` if it exists (it must come from the same config,
        seed and data).
    specular : bool, optional
        Override the config/dataset choice of a specular lobe.
    callback : callable, optional
        ``callback(stage, field, model, stats_entry)`` after each stage (outside the timing).
    stop_after_stage : int, optional
        Stop after this stage (used to test resuming).
    desc : str
        Progress bar label.
    freeze : bool or 'auto'
        Replay a stage's steps as frozen functions (:func:`drjit.freeze`, see :func:`step`)
        instead of tracing every step: ``True`` in every stage, ``False`` in none, ``'auto'`` in
        the grid stages of at most :data:`FREEZE_MAX_CELLS` cells, whose steps are short enough
        for the tracing to matter.  The results are the same.
    """
    if freeze not in (True, False, "auto"):
        raise ValueError(f"freeze: expected True, False or 'auto', got {freeze!r}")
    cfg = config if config is not None else make_preset("default")
    if not isinstance(cfg, FitConfig):
        raise ValueError(f"config: expected a FitConfig, got {type(cfg).__name__}")
    if not isinstance(data, FitData):
        raise ValueError(f"data: expected a FitData, got {type(data).__name__}")
    if resume and checkpoint is None:
        raise ValueError("resume: needs a checkpoint path")
    seed = int(seed)
    digest = data.digest()
    rays = Rays(data, cfg.background)
    ck = Path(checkpoint) if checkpoint is not None else None

    start, stats, params = 0, [], None
    if resume and ck is not None and ck.exists():
        header, params = load_checkpoint(ck)
        if header["config"] != cfg.to_dict() or header["seed"] != seed or header["digest"] != digest:
            raise ValueError(f"checkpoint {ck}: made by a fit with another config, seed or dataset")
        start = int(header["stage"]) + 1
        stats = list(header["stats"])
    spec = cfg.specular and not data.diffuse_only if specular is None else bool(specular)
    if params is None:
        params = initial_params(data, cfg, spec, unknown_lights=not data.lights)
    model = _model_for(data, cfg, stage_field(data, params), spec)
    integ = mi.load_dict({"type": "field_fit", "step_scale": float(cfg.step_scale),
                          "normal_weight": float(cfg.weights.normal)})
    integ.model = model
    hull = None
    if cfg.hull_carve:
        hull = visual_hull(data.cameras, data.mask_views(cfg.hull_threshold), data.bbox_min, data.bbox_max,
                           stage_shape(data, max(64, cfg.resolutions[0])), cfg.hull_threshold, supersample=1)

    kinds = stage_kinds(cfg)
    n_stages = len(kinds)
    for index in range(start, n_stages):
        t_stage = time.perf_counter()
        st, params = begin_stage(index, params, data, cfg, model, integ, rays, hull, seed)
        st.freeze = freeze is True or (freeze == "auto" and st.kind == "grid"
                                       and int(np.prod(params["sigma"].shape[:3])) <= FREEZE_MAX_CELLS)
        losses_, mses = [], []
        grid = [int(n) for n in params["sigma"].shape[2::-1]]  # (X, Y, Z) voxels of the dense grids
        bar = progress(range(st.iterations), desc=f"{desc} {grid_text(st.resolution, grid)}"
                       + ("" if st.kind == "grid" else " " + st.kind), leave=False)
        pending = []  # the steps' losses, read back in groups: a read waits for the device
        for it in bar:
            with local_scatter_reductions():  # one adjoint kernel for every stage's grids
                pending.append(step(st, it))
            last = it == st.iterations - 1
            shown = last or it % READ_EVERY == READ_EVERY - 1
            if not (shown or cfg.plateau > 0):  # the plateau rule needs every step's loss
                continue
            for lv, mv in pending:
                losses_.append(float(lv[0]))
                mses.append(float(mv[0]))
            pending = []
            if shown:
                bar.set_postfix(loss=f"{losses_[-1]:.4f}",
                                psnr=f"{-10 * math.log10(max(np.mean(mses[-20:]), 1e-10)):.2f}")
            if not last and plateaued(losses_, cfg.plateau, cfg.plateau_window):
                break
        bar.close()
        st.frozen = None  # its recordings refer to the stage: free them with it
        params = st.params_numpy(params)
        seconds = time.perf_counter() - t_stage
        tail = mses[-max(1, min(20, len(mses))):] if mses else [float("nan")]
        entry = {"stage": index, "resolution": st.resolution, "grid": grid, "iterations": len(losses_),
                 "planned": st.iterations,
                 "seconds": seconds, "kind": st.kind,
                 "loss": float(np.mean(losses_[-20:])) if losses_ else float("nan"),
                 "loss_first": float(losses_[0]) if losses_ else float("nan"),
                 "psnr": float(-10 * math.log10(max(float(np.mean(tail)), 1e-10)))}
        stats.append(entry)
        if ck is not None:
            save_checkpoint(ck, index, params, cfg.to_dict(), seed, digest, stats)
        if callback is not None:
            f = result_field(params, cfg, data, seed, stats, spec)
            callback(index, f, ShadingModel.from_field(f), entry)
        if stop_after_stage is not None and index >= stop_after_stage:
            break
    field = result_field(params, cfg, data, seed, stats, spec)
    return FitResult(field, params, stats)


def fit(dataset, out_path, preset: str = "default", resume: bool = False, seed: int = 0,
        config: FitConfig | None = None, specular: bool | None = None,
        hide_lights: bool = False, bbox=None) -> FitResult:
    """Fit ``dataset`` (a directory) and write the field to ``out_path`` (``.npz``).

    ``bbox`` ``(min xyz, max xyz)`` overrides the field box (see :func:`fit_data`).

    Stage checkpoints go to ``out_path + '.ckpt.npz'`` and are removed once the field
    is written; ``resume=True`` continues from it (and says on stderr when there is none,
    so the fit starts from scratch).  Temporaries of the checkpoint left by a killed fit
    are removed first (one line each on stderr).
    """
    from ..field.io import save_field

    out_path = Path(out_path)
    if out_path.suffix != ".npz":
        raise ValueError(f"out: expected a .npz path, got {out_path}")
    cfg = config if config is not None else make_preset(preset)
    data = fit_data(dataset, "train", hide_lights=hide_lights, bbox=bbox, box=cfg.box, cells=cfg.resolutions[0])
    ck = checkpoint_path(out_path)
    remove_stale_temporaries(ck)
    if resume and not ck.exists():
        note(f"no checkpoint {ck} to resume from; starting from scratch")
    res = fit_field(data, cfg, seed=seed, checkpoint=ck, resume=resume, specular=specular)
    save_field(res.field, out_path)
    if ck.exists():
        ck.unlink()
    return res
