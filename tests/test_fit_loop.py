"""The fit loop as parts: reproducibility, hull carving, the alpha and entropy terms, checkpoints."""
import json
import subprocess

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.fit import FitData, fit, fit_field
from npr_mi.fit.checkpoint import CHECKPOINT_VERSION, checkpoint_path, load_checkpoint, save_checkpoint
from npr_mi.fit.config import LossWeights, preset
from npr_mi.fit.hull import hull_mask, visual_hull

from helpers import SPHERE_LIGHTS, sphere_fit_data

RADIUS = 0.6
LIGHTS = SPHERE_LIGHTS


@pytest.fixture(scope="module")
def data():
    return sphere_fit_data(RADIUS)[0]


def _tiny(**kw):
    base = dict(resolutions=(8, 16), iterations=(3, 3), batch_rays=256, shadow_refresh=2, light_grid_res=8)
    base.update(kw)
    return preset("fast", **base)


def test_one_thread_fit_is_bit_identical(data, tmp_path):
    n = dr.thread_count()
    dr.set_thread_count(1)
    try:
        cfg = _tiny(refine_iterations=2)
        a = fit_field(data, cfg, seed=7)
        b = fit_field(data, cfg, seed=7)
        ck = tmp_path / "f.ckpt.npz"
        fit_field(data, cfg, seed=7, checkpoint=ck, stop_after_stage=0)
        r = fit_field(data, cfg, seed=7, checkpoint=ck, resume=True)
    finally:
        dr.set_thread_count(n)
    assert set(a.params) == set(b.params) == set(r.params) == {"sigma", "albedo", "normal"}
    for k in a.params:
        assert np.array_equal(a.params[k], b.params[k]), k
        assert np.array_equal(a.params[k], r.params[k]), k  # resumed = uninterrupted, bit for bit
    assert [s["loss"] for s in a.stats] == [s["loss"] for s in b.stats]
    c = fit_field(data, cfg, seed=8)  # the comparison can fail: another seed, another field
    assert not np.array_equal(a.params["sigma"], c.params["sigma"])


@pytest.mark.parametrize("hidden", [False, True], ids=["known-lights", "hidden-lights"])
def test_frozen_steps_replay_the_traced_steps_bit_for_bit(data, hidden, monkeypatch):
    """From a stage's second step on, a step replays recorded kernels (``dr.freeze``) instead of
    being traced: on one thread the fit equals one traced at every step, bit for bit, through grid,
    band and refinement stages, TV and plain steps, shadow refreshes and (lights hidden) the light
    parameters and terms; the step's body is traced a few times per frozen stage, not once per
    step; by default (``'auto'``) only the small grid stages are frozen."""
    from dataclasses import replace

    from npr_mi.fit import loop

    d = replace(data, lights=()) if hidden else data
    cfg = _tiny(iterations=(6, 6), band_factor=2, band_iterations=6, refine_iterations=4, tv_every=2,
                shadow_refresh=3, band_albedo=True)
    traced = []
    body = loop._step_on_device
    monkeypatch.setattr(loop, "_step_on_device", lambda *a: traced.append(a[-1]) or body(*a))
    n = dr.thread_count()
    dr.set_thread_count(1)
    try:
        a = fit_field(d, cfg, seed=5, freeze=False)
        every = list(traced)
        traced.clear()
        b = fit_field(d, cfg, seed=5, freeze=True)
        frozen = list(traced)
        traced.clear()
        c = fit_field(d, cfg, seed=5)  # 'auto': the grid stages (8³, 16³) frozen, band and refinement traced
    finally:
        dr.set_thread_count(n)
    steps = 6 + 6 + 6 + 4
    assert len(every) == steps
    assert 4 * 2 <= len(frozen) <= 4 * 3, frozen  # per stage: step 0, then a recording per TV variant
    assert 2 * 2 <= len(traced) - (6 + 4) <= 2 * 3, traced
    assert set(a.params) == set(b.params) == set(c.params) and ("env" in a.params) == hidden
    for k in a.params:
        assert np.array_equal(a.params[k], b.params[k]), k
        assert np.array_equal(a.params[k], c.params[k]), k
    assert [s["loss"] for s in a.stats] == [s["loss"] for s in b.stats] == [s["loss"] for s in c.stats]
    with pytest.raises(ValueError, match="freeze"):
        fit_field(d, cfg, freeze="always")


def test_numpy_uploads_inside_a_frozen_function_are_a_clear_error_and_tables_are_its_inputs():
    """A frozen function cannot record a host upload (Dr.Jit would abort the process): ``upload``
    refuses with a Python error naming the way out, and a :func:`~npr_mi.jit.constant` table
    made outside reaches a frozen function through ``state_fn`` and is the same object per key."""
    from npr_mi.jit import constant, constants, upload

    f = dr.freeze(lambda x: x + upload(np.ones(3)))
    with pytest.raises(RuntimeError) as e:
        f(mi.Float([1.0, 2.0, 3.0]))
    chain, err = [], e.value
    while err is not None:
        chain.append(str(err))
        err = err.__cause__
    assert any("numpy data cannot enter a frozen function" in m for m in chain), chain
    t = constant(("test-table", 3), lambda: np.arange(3.0))
    assert constant(("test-table", 3), lambda: np.zeros(3)) is t  # made once per key
    g = dr.freeze(lambda x: x + constant(("test-table", 3), None), state_fn=lambda x: constants())
    for _ in range(3):  # recorded, then replayed
        assert np.array_equal(np.array(g(mi.Float([1.0, 1.0, 1.0]))), [1.0, 2.0, 3.0])


def test_frozen_functions_run_with_the_garbage_collector_paused():
    """A collection during a recording may free numpy memory Dr.Jit mapped, which aborts the
    process: :class:`~npr_mi.jit.Frozen` pauses the collector in its calls (recording and replay)
    and restores it after, also when the function raises."""
    import gc

    from npr_mi.jit import Frozen

    seen = []
    f = Frozen(lambda x: seen.append(gc.isenabled()) or x * 2.0)
    assert gc.isenabled()
    for _ in range(3):
        assert np.array_equal(np.array(f(mi.Float([1.0, 2.0]))), [2.0, 4.0])
    assert seen and not any(seen) and gc.isenabled() and f.n_recordings >= 1
    g = Frozen(lambda x: 1 / 0)
    with pytest.raises(Exception):
        g(mi.Float([1.0]))
    assert gc.isenabled()


def test_hull_carving_keeps_sigma_inside_the_dilated_hull(data):
    cfg = _tiny(iterations=(4, 4), lr_sigma=40.0)
    res = fit_field(data, cfg, seed=0)
    hull = visual_hull(data.cameras, data.images[..., 3], data.bbox_min, data.bbox_max, 64,
                       cfg.hull_threshold, supersample=1)
    free = hull_mask(hull, 16, dilate=2)
    assert 0.05 < free.mean() < 0.8  # the mask carves a real part of the box
    sigma = res.params["sigma"][..., 0]
    assert np.all(sigma[~free] == 0.0) and sigma[free].max() > 1.0
    # the sphere's own voxels are never carved
    c = data.bbox_min[0] + (np.arange(16) + 0.5) * (data.bbox_max[0] - data.bbox_min[0]) / 16
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    assert free[np.sqrt(x * x + y * y + z * z) < RADIUS].all()
    uncarved = fit_field(data, cfg.replace(hull_carve=False), seed=0)
    assert np.abs(uncarved.params["sigma"][..., 0][~free]).max() > 0.0  # carving did the zeroing


def test_hull_mask_of_one_voxel_is_its_block_dilated():
    hull = np.zeros((8, 8, 8), np.float32)
    hull[3, 4, 5] = 0.3
    m = hull_mask(hull, 16, dilate=0)
    assert m.sum() == 8 and m[6:8, 8:10, 10:12].all()  # one coarse voxel = a 2×2×2 block
    m1 = hull_mask(hull, 16, dilate=1)
    assert m1.sum() == 4 ** 3 and m1[5:9, 7:11, 9:13].all()


# entropy alone: empty texels (σ = 0) receive gradients too, and Adam's near-unit steps at a large
# rate make them flicker between 0 and lr; a smaller rate over more steps descends (measured 0.49)
@pytest.mark.parametrize("term,iterations,lr", [("alpha", 25, 8.0), ("entropy", 60, 2.0)])
def test_a_ray_term_alone_lowers_itself(data, term, iterations, lr):
    zero = {k: 0.0 for k in ("photometric", "alpha", "tv_sigma", "tv_albedo", "tv_albedo_l1", "tv_albedo_l1_sigma", "normal", "entropy")}
    w = LossWeights(**{**zero, term: 1.0})
    res = fit_field(data, _tiny(resolutions=(16,), iterations=(iterations,), batch_rays=1024, weights=w,
                                lr_sigma=lr, hull_carve=False), seed=1)
    s = res.stats[0]
    assert s["loss"] < 0.8 * s["loss_first"], s  # the stats' loss is that term alone
    if term == "alpha":  # opacity moved towards the masks: silhouettes of the loose hull shrink
        from npr_mi.field.march import render_aovs

        op = render_aovs(res.field, data.cameras[0], aovs=("opacity",))["opacity"]
        start = fit_field(data, _tiny(resolutions=(16,), iterations=(0,), hull_carve=False)).field
        op0 = render_aovs(start, data.cameras[0], aovs=("opacity",))["opacity"]
        a = data.images[0, ..., 3]
        assert np.abs(op - a).mean() < 0.8 * np.abs(op0 - a).mean()


def test_checkpoint_round_trip_and_refusals(tmp_path):
    ck = tmp_path / "f.npz.ckpt.npz"
    params = {"sigma": np.arange(8, dtype=np.float32).reshape(2, 2, 2, 1), "env": np.ones(27, np.float32)}
    save_checkpoint(ck, 1, params, {"a": 1}, 3, "abc", [{"stage": 0}])
    header, got = load_checkpoint(ck)
    assert header == {"version": CHECKPOINT_VERSION, "stage": 1, "config": {"a": 1}, "seed": 3,
                      "digest": "abc", "stats": [{"stage": 0}]}
    assert all(np.array_equal(got[k], v) for k, v in params.items())
    assert [p.name for p in tmp_path.iterdir()] == [ck.name]  # no temporary left
    ck.write_bytes(ck.read_bytes()[:50])
    with pytest.raises(ValueError, match=f"checkpoint {ck}: unreadable"):
        load_checkpoint(ck)
    with open(ck, "wb") as f:
        np.savez(f, header=np.frombuffer(json.dumps({"version": 0}).encode(), np.uint8))
    with pytest.raises(ValueError, match="version 0"):
        load_checkpoint(ck)


def test_fit_removes_stale_temporaries_and_says_resume_starts_fresh(data, tmp_path, capfd):
    out = tmp_path / "f.npz"
    ck = checkpoint_path(out)
    p = subprocess.Popen(["true"])
    p.wait()  # a process that is gone
    stale = tmp_path / f".{ck.name}.tmp-{p.pid}-x1y2.npz"
    stale.write_bytes(b"half a checkpoint")
    live = tmp_path / f".{ck.name}.tmp-1-x3y4.npz"  # pid 1 is alive: another fit still writing
    live.write_bytes(b"in progress")
    fit(data, out, config=_tiny(iterations=(1, 1)), resume=True)
    err = capfd.readouterr().err
    assert not stale.exists() and live.exists() and out.is_file() and not ck.exists()
    assert str(stale) in err and "starting from scratch" in err and str(ck) in err


def test_lights_the_model_cannot_shade_fall_back(data):
    from npr_mi.field.shading_model import ShadingModel
    from npr_mi.fit import fit_data
    from npr_mi.shading.lights import model_lights

    env = [{"type": "envmap", "filename": "sky.exr"}, LIGHTS[0]]
    assert model_lights(env) is None and model_lights([]) is None and model_lights(LIGHTS) == LIGHTS
    d = fit_data({"cameras": data.cameras, "images": data.images, "lights": env,
                  "meta": {"bbox": [[-RADIUS] * 3, [RADIUS] * 3]}})
    assert d.lights == []  # an environment map: the fit estimates the lighting
    assert fit_data({"cameras": data.cameras, "images": data.images, "lights": LIGHTS}).lights == LIGHTS
    field = fit_field(data, _tiny(iterations=(1, 0)), seed=0).field
    own = ShadingModel.from_field(field, lights=env)
    assert [L["type"] for L in own.lights] == ["directional", "constant"]  # the field's own
    new = ShadingModel.from_field(field, lights=[{"type": "point", "position": [0, 3, 0], "intensity": 5.0}])
    assert [L["type"] for L in new.lights] == ["point"]


def test_digest_sees_the_principal_point(data):
    import dataclasses

    from npr_mi.data import Camera

    c = data.cameras[0]
    shifted = Camera(c.c2w, c.width, c.height, c.fov_x, cx=c.cx + 0.5)
    moved = dataclasses.replace(data, cameras=[shifted] + list(data.cameras[1:]))
    same = dataclasses.replace(data, cameras=[Camera(c.c2w, c.width, c.height, c.fov_x)] + list(data.cameras[1:]))
    assert moved.digest() != data.digest()  # a checkpoint of other intrinsics must not resume
    assert same.digest() == data.digest()


def test_a_field_without_lights_needs_lights_to_be_shaded():
    from npr_mi.field import Field
    from npr_mi.field.shading_model import ShadingModel

    f = Field(np.full(3, -1.0), np.full(3, 1.0), np.ones((4, 4, 4), np.float32),
              albedo=np.full((4, 4, 4, 3), 0.5, np.float32))
    with pytest.raises(ValueError, match="lights"):
        ShadingModel.from_field(f)  # no fitted environment, no lights given
    m = ShadingModel.from_field(f, lights=LIGHTS)  # the dataset's lights shade it
    assert not m.unknown_lights


def test_plateau_rule_compares_two_windows():
    from npr_mi.fit.loop import plateaued

    falling = list(np.linspace(1.0, 0.5, 40))
    assert not plateaued(falling[:9], 0.01, 5)  # fewer than two windows: never flat
    assert not plateaued(falling, 0.1, 5)  # still falling ~12 % per window
    assert plateaued(falling, 0.15, 5)  # ... which a 15 % rule calls flat
    assert plateaued([0.5] * 10, 0.01, 5) and not plateaued([0.5] * 10, 0.0, 5)  # 0: off
    noisy = [0.5 + 0.01 * (-1) ** i for i in range(20)]
    assert plateaued(noisy, 0.01, 5) and not plateaued(falling[:10] + [float("nan")] * 10, 0.01, 5)


def test_a_stage_stops_when_its_loss_flattens(data):
    """With a plateau rule a stage ends once its loss is flat; its entry says how far it got."""
    full = fit_field(data, _tiny(iterations=(12, 4)), seed=3)
    cut = fit_field(data, _tiny(iterations=(12, 4), plateau=0.9, plateau_window=2), seed=3)
    assert [s["iterations"] for s in full.stats] == [12, 4] and [s["planned"] for s in full.stats] == [12, 4]
    assert [s["iterations"] for s in cut.stats] == [4, 4]  # two windows of 2, then 'flat' at 90 %
    assert [s["planned"] for s in cut.stats] == [12, 4]
    assert cut.field.meta["fit_stats"][0]["iterations"] == 4


def _first_stage(data, cfg, params):
    """The model and the first stage of a fit of ``data`` from ``params`` (no checkpoint)."""
    from npr_mi.fit.data import Rays
    from npr_mi.fit.loop import _model_for, begin_stage
    from npr_mi.fit.params import stage_field

    model = _model_for(data, cfg, stage_field(data, params), False)
    integ = mi.load_dict({"type": "field_fit", "step_scale": 0.75})
    integ.model = model
    return model, begin_stage(0, params, data, cfg, model, integ, Rays(data, cfg.background), None, 0)[0]


def test_albedo_shading_term_alone_unbakes_the_light_from_the_albedo(data):
    """Unknown lights: an albedo made brighter where the sun lights the sphere; the term alone
    flattens it (and is not used with known lights)."""
    from npr_mi.field.normals import normal_blur_voxels
    from npr_mi.fit import losses
    from npr_mi.fit.hull import world_config
    from npr_mi.fit.loop import step
    from npr_mi.fit.params import initial_params

    zero = {k: 0.0 for k in ("photometric", "alpha", "tv_sigma", "tv_albedo", "tv_albedo_l1", "tv_albedo_l1_sigma", "normal", "entropy")}
    cfg = _tiny(resolutions=(16,), iterations=(40,), tv_every=1, frozen=("sigma",),
                weights=LossWeights(**zero, albedo_shading=1.0))
    hidden = FitData(data.cameras, data.images, [], data.bbox_min, data.bbox_max, diffuse_only=True)
    params = initial_params(hidden, cfg, False, unknown_lights=True)
    wcfg = world_config(cfg, data.bbox_min, data.bbox_max)
    sv = losses.surface_voxels(params["sigma"][..., 0], normal_blur_voxels(wcfg.normal_grid_blur, 16),
                               wcfg.normal_sigma_sat)
    l = -np.asarray(LIGHTS[0]["direction"]) / np.linalg.norm(LIGHTS[0]["direction"])
    shade = np.maximum(sv["normal"] @ l, 0.0)
    alb = params["albedo"].reshape(-1, 3)
    alb[sv["index"]] = (0.25 + 0.5 * shade)[:, None] * np.array([1.0, 0.8, 0.6])
    model, st = _first_stage(hidden, cfg, params)
    assert st.surface is not None and dr.width(st.surface["index"]) == len(sv["index"])

    def beta2():
        sf = st.surface
        D = model.diffuse_light(sf["p"], sf["n"])
        y = losses.LUMA[0] * D[0] + losses.LUMA[1] * D[1] + losses.LUMA[2] * D[2]
        return float(losses.albedo_shading_slope(st.opt["albedo"], sf["index"], y, sf["weight"])[0])

    b0 = beta2()
    assert b0 > 0.05  # the baked albedo rises with the model's own diffuse light
    for it in range(cfg.iterations[0]):
        step(st, it)
    assert beta2() < 0.2 * b0
    a = np.array(st.opt["albedo"]).reshape(-1, 3)[sv["index"]]
    assert np.all(np.isfinite(a)) and np.all((a >= 0) & (a <= 1))
    # off (weight 0), or known lights: no surface set, no work
    cfg0 = cfg.replace(weights=LossWeights(**{**zero, "alpha": 1.0, "albedo_shading": 0.0}))
    _, st0 = _first_stage(hidden, cfg0, params)
    assert st0.surface is None
    _, st1 = _first_stage(data, cfg, params)
    assert st1.surface is None


@pytest.mark.parametrize("term,frozen", [("tv_albedo_l1", ("sigma",)), ("tv_albedo_l1_sigma", ())])
def test_l1_albedo_tv_weight_reaches_the_fit_and_lowers_the_albedo_variation(data, term, frozen):
    """``weights.tv_albedo_l1`` with σ fixed, ``weights.tv_albedo_l1_sigma`` beside a fitted σ: from
    the same noisy albedo, steps with the term end with a lower L1 total variation of the albedo
    than the same steps without it, and stay finite in [0, 1]."""
    from npr_mi.fit import losses
    from npr_mi.fit.loop import step
    from npr_mi.fit.params import initial_params

    rng = np.random.default_rng(7)
    end = {}
    for w in (0.0, 1.0):
        cfg = _tiny(resolutions=(16,), iterations=(12,), tv_every=1, frozen=frozen,
                    weights=LossWeights(**{"tv_albedo_l1": 0.0, term: w}))
        params = initial_params(data, cfg, False, unknown_lights=False)
        if not end:
            noise = rng.uniform(-0.2, 0.2, params["albedo"].shape).astype(np.float32)
        params["albedo"] = np.clip(params["albedo"] + noise, 0.0, 1.0)
        _, st = _first_stage(data, cfg, params)
        assert ("sigma" in st.opt) == (not frozen)
        tv0 = float(losses.total_variation(st.opt["albedo"], st.tv_pairs, eps=losses.TV_L1_EPS)[0])
        for it in range(cfg.iterations[0]):
            step(st, it)
        a = np.array(st.opt["albedo"])
        assert np.all(np.isfinite(a)) and a.min() >= 0.0 and a.max() <= 1.0
        end[w] = float(losses.total_variation(st.opt["albedo"], st.tv_pairs, eps=losses.TV_L1_EPS)[0])
        assert tv0 > 0.0
    assert end[1.0] < 0.8 * end[0.0]


def test_each_l1_albedo_weight_acts_in_its_stages_at_its_grids_resolution(data, monkeypatch):
    """``tv_albedo_l1`` acts only in the stages that fit no density, ``tv_albedo_l1_sigma`` only
    in those that fit σ; each step's term is the weight × ``tv_every`` × the grid's largest side
    / 128 times the L1 total variation."""
    from npr_mi.fit import loop, losses

    calls = []
    tv = losses.total_variation

    def counting(t, pairs=None, eps=None):
        if eps is not None:
            calls.append(max(t.shape[:3]))
        return tv(t, pairs, eps=eps)

    monkeypatch.setattr(losses, "total_variation", counting)
    cfg = _tiny(resolutions=(8, 16), iterations=(2, 3), tv_every=1, refine_iterations=0,
                weights=LossWeights(tv_albedo_l1=1.0, tv_albedo_l1_sigma=0.0))
    fit_field(data, cfg, freeze=False)  # every step traced: one call per step that evaluates it
    assert calls == []
    fit_field(data, cfg.replace(refine_iterations=3), freeze=False)
    assert calls == [16] * 3
    calls.clear()
    w = LossWeights(tv_albedo_l1=0.0, tv_albedo_l1_sigma=0.5)
    fit_field(data, cfg.replace(refine_iterations=3, weights=w), freeze=False)
    assert calls == [8] * 2 + [16] * 3  # the grid stages, not the refinement

    # the weight that multiplies the term: the grid's side / 128, times the weight and tv_every
    scales = []
    opaque = loop.dr.opaque

    def recording(tp, value, *a, **k):
        if tp is mi.Float:
            scales.append(float(value))
        return opaque(tp, value, *a, **k)

    monkeypatch.setattr(loop.dr, "opaque", recording)
    fit_field(data, _tiny(resolutions=(8,), iterations=(1,), tv_every=2, refine_iterations=0, weights=w),
              freeze=False)
    assert pytest.approx(2 * 0.5 * 8 / losses.TV_L1_RES) in scales


def test_fitted_grids_are_zero_where_no_lookup_can_read_them_and_render_the_same(data):
    """The fit's field keeps albedo (and roughness) and normals only on the texels a lookup at a point
    holding density can read (:func:`~npr_mi.fit.params.readable_texels`): zero elsewhere, and
    its AOVs equal those of the same grids kept whole, bit for bit."""
    from npr_mi.field.grid import Field
    from npr_mi.field.march import render_aovs
    from npr_mi.fit.params import readable_texels

    res = fit_field(data, _tiny(resolutions=(8, 16), iterations=(6, 6), refine_iterations=3), seed=1)
    f, p = res.field, res.params
    reach = readable_texels(f.sigma)
    assert 0.05 < reach.mean() < 0.9  # the box holds texels out of reach
    whole_albedo = p["albedo"]
    assert np.abs(whole_albedo[~reach]).max() > 0.1  # ... and the fit left values there
    assert f.roughness is None  # a diffuse dataset
    assert np.all(f.albedo[~reach] == 0) and np.all(f.normal[~reach] == 0)
    np.testing.assert_array_equal(f.albedo[reach], whole_albedo[reach])
    whole = Field(f.bbox_min, f.bbox_max, f.sigma, albedo=whole_albedo, normal=p["normal"],
                  occupancy=f.occupancy, meta=f.meta)
    for cam in data.cameras[:3]:
        a = render_aovs(f, cam, aovs=("albedo", "normal", "opacity"))
        b = render_aovs(whole, cam, aovs=("albedo", "normal", "opacity"))
        assert a["opacity"].max() > 0.5
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # shaded with the refinement's normal grid: the same pixels
    from npr_mi.field.shading_model import ShadingModel, render_rgb, shades_with_normal_grid

    assert shades_with_normal_grid(f) and shades_with_normal_grid(whole)
    rgb_a, _ = render_rgb(ShadingModel.from_field(f), data.cameras[0])
    rgb_b, _ = render_rgb(ShadingModel.from_field(whole), data.cameras[0])
    assert rgb_a.max() > 0.1
    np.testing.assert_array_equal(rgb_a, rgb_b)


def test_rays_that_cannot_meet_density_are_left_out_of_the_batches(data):
    """A stage draws its rays among those with a sample in its support (or a non-zero alpha): the
    others render no opacity at any jitter after the stage's steps, so their loss and gradients
    were exactly zero."""
    from npr_mi.fit import loop
    from npr_mi.fit.params import initial_params, stage_field

    cfg = _tiny(resolutions=(32,), iterations=(20,), lr_sigma=40.0, light_grid_res=32)
    rays = loop.Rays(data, cfg.background)
    params = initial_params(data, cfg, False, False)
    model = loop._model_for(data, cfg, stage_field(data, params), False)
    integ = mi.load_dict({"type": "field_fit", "step_scale": float(cfg.step_scale)})
    integ.model = model
    hull = visual_hull(data.cameras, data.mask_views(cfg.hull_threshold), data.bbox_min, data.bbox_max,
                       64, cfg.hull_threshold, supersample=1)
    st, params = loop.begin_stage(0, params, data, cfg, model, integ, rays, hull, 0)
    assert st.pool is not None and 0.2 < len(st.pool) / len(rays) < 0.9
    out = np.setdiff1d(np.arange(len(rays)), st.pool)
    assert np.all(rays.alpha[out] == 0)
    assert (rays.alpha[st.pool] > 0).sum() == (rays.alpha > 0).sum()  # every ray on the object is kept
    for it in range(st.iterations):
        idx, _ = rays.draw(st.seed, st.index, it, cfg.batch_rays, pool=st.pool)
        assert np.isin(idx, st.pool).all()
        loop.step(st, it)
    integ.set_support(None)  # the whole chord: σ anywhere
    o, d, _, _ = rays.batch(out)
    with dr.suspend_grad():
        for j in (0.0, 0.37, 0.999):
            L, A = integ.march(dr.ADMode.Primal, o, d, dr.full(mi.Float, j, len(out)))[:2]
            assert float(dr.max(A)[0]) == 0.0
    o, d, _, _ = rays.batch(st.pool)
    with dr.suspend_grad():
        A = integ.march(dr.ADMode.Primal, o, d, dr.full(mi.Float, 0.5, len(st.pool)))[1]
    assert float(dr.max(A)[0]) > 0.5  # the test can fail: the kept rays do meet the sphere


def test_rays_are_ordered_by_sample_count_on_the_device():
    """The step's ray order (by samples per ray) comes from a device counting sort: a permutation
    whose keys never decrease, with negative and NaN counts first and huge ones last; on one
    thread it is numpy's stable argsort, so a one-thread fit stays bit-identical."""
    from npr_mi.jit import ORDER_BUCKETS, order_by_count

    rng = np.random.default_rng(4)
    k = rng.integers(0, 60, 5000).astype(np.float32)
    k[:3] = (-2.0, np.nan, 1e9)
    perm = np.array(order_by_count(mi.Float(k)))
    assert np.array_equal(np.sort(perm), np.arange(len(k)))
    key = np.clip(np.nan_to_num(k, nan=0.0), 0, ORDER_BUCKETS - 1)
    assert np.all(np.diff(key[perm]) >= 0)
    assert set(perm[:2]) >= {0} and perm[-1] == 2  # -2 in the first bucket, 1e9 in the last
    n = dr.thread_count()
    dr.set_thread_count(1)
    try:
        one = np.array(order_by_count(mi.Float(k)))
    finally:
        dr.set_thread_count(n)
    assert np.array_equal(one, np.argsort(key, kind="stable"))
    with pytest.raises(ValueError, match="buckets"):
        order_by_count(mi.Float(k), 0)


def test_the_fit_shades_past_the_entry_with_the_normal_opacity_of_its_config(data):
    """The fit's shading model takes ``normal_opacity`` from the config (0 in the frozen baselines, and
    when the normal grid is learned); the field's renders then shade as the fit did."""
    from npr_mi.field.grid import Field
    from npr_mi.field.shading_model import ShadingModel
    from npr_mi.fit.loop import _model_for

    field = Field(data.bbox_min, data.bbox_max, np.zeros((8, 8, 8), np.float32))
    assert _model_for(data, preset("default"), field).normal_opacity == 0.15
    assert _model_for(data, preset("baseline"), field).normal_opacity == 0.0
    assert _model_for(data, preset("default", lr_normal=0.03), field).normal_opacity == 0.0
    field.normal = np.zeros((8, 8, 8, 3), np.float32)
    field.meta = {"shaded_with_normal_grid": True, "lights": data.lights,
                  "fit_config": preset("default").to_dict()}
    assert ShadingModel.from_field(field).normal_opacity == 0.15
