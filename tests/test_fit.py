"""Fitting: radiative backprop against plain AD, a tiny sphere fit, resume, stability, skipped work."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data import Camera, sphere_cameras
from npr_mi.field.grid import Field
from npr_mi.field.normals import smoothed_normals
from npr_mi.field.shading_model import ShadingModel, render_rgb, shades_with_normal_grid
from npr_mi.fit import FitData, field_box, fit_field
from npr_mi.fit.checkpoint import checkpoint_path
from npr_mi.fit.params import normal_grid
from npr_mi.jit import upload
from npr_mi.fit.config import FitConfig, LossWeights, preset
from npr_mi.fit.hull import hull_mask, visual_hull
from npr_mi.field.sh import constant_radiance_coeffs, sh_basis, sh_irradiance

ALBEDO = (0.7, 0.4, 0.2)
LIGHT_DIR = (-0.4, -1.0, -0.3)
RADIUS = 0.7


def _render_sphere(cams, spp=16):
    scene = mi.load_dict({
        "type": "scene",
        "obj": {"type": "sphere", "radius": RADIUS,
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(ALBEDO)}}},
        "sun": {"type": "directional", "direction": list(LIGHT_DIR),
                "irradiance": {"type": "rgb", "value": [3.0] * 3}},
        "amb": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3] * 3}},
        "integrator": {"type": "path", "max_depth": 2, "hide_emitters": True},
    })
    imgs = []
    for c in cams:
        img = np.array(mi.render(scene, sensor=c.sensor(spp=spp)), np.float32)
        a = img[..., 3:4]
        rgb = np.where(a > 1e-4, img[..., :3] / np.maximum(a, 1e-4), 0.0)
        imgs.append(np.concatenate([rgb, a], -1))
    return np.stack(imgs)


LIGHTS = [{"type": "directional", "direction": list(LIGHT_DIR), "irradiance": [3.0] * 3},
          {"type": "constant", "radiance": [0.3] * 3}]


@pytest.fixture(scope="module")
def sphere_data():
    cams = sphere_cameras(6, 4.5, np.radians(45), 32, seed=1)
    lo, hi = field_box(([-RADIUS] * 3, [RADIUS] * 3), margin=0.3)
    return FitData(cams, _render_sphere(cams), LIGHTS, lo, hi, diffuse_only=True)


def _tiny(**kw):
    base = dict(resolutions=(8, 16), iterations=(4, 4), batch_rays=512, shadow_refresh=3,
                light_grid_res=16)
    base.update(kw)
    return preset("fast", **base)


# ----------------------------------------------------------- the model ---
def test_sh_constant_environment_gives_pi_l():
    c = constant_radiance_coeffs((0.3, 0.5, 0.7), 2)
    n = np.random.default_rng(0).normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    E = sh_irradiance([c[k] for k in range(len(c))], n, 2)
    np.testing.assert_allclose(E, np.broadcast_to(np.pi * np.array([0.3, 0.5, 0.7]), E.shape),
                               rtol=1e-5)


def test_sh_basis_orthonormal():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Y = np.stack(sh_basis(d, 2), -1)
    gram = 4 * np.pi * Y.T @ Y / len(d)
    np.testing.assert_allclose(gram, np.eye(9), atol=0.03)


def test_visual_hull_contains_sphere_and_carves_outside(sphere_data):
    d = sphere_data
    hull = visual_hull(d.cameras, d.images[..., 3], d.bbox_min, d.bbox_max, 24)
    c = (np.arange(24) + 0.5) / 24 * (d.bbox_max[0] - d.bbox_min[0]) + d.bbox_min[0]
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    assert hull[r < RADIUS - 0.1].min() == 1.0
    assert hull[r > RADIUS + 0.35].max() == 0.0
    m = hull_mask(hull, 12, dilate=0)
    assert m.shape == (12, 12, 12) and m[6, 6, 6] and not m[0, 0, 0]


def _grad_model(sigma, res=16, specular=False):
    field = Field([-1] * 3, [1] * 3, np.zeros((res, res, res), np.float32))
    m = ShadingModel(field, LIGHTS, specular=specular)
    s = upload(np.asarray(sigma)[..., None], mi.TensorXf)  # aligned, as the fit's
    a = upload(np.full((res, res, res, 3), 0.5), mi.TensorXf)
    dr.enable_grad(s, a)
    params = {"sigma": s, "albedo": a}
    if specular:
        r = upload(np.full((res, res, res, 1), 0.4), mi.TensorXf)
        dr.enable_grad(r)
        params["roughness"] = r
    m.set_params(params)
    m.refresh_shadows(8)
    return m, params


def _rays(n=64, seed=0):
    rng = np.random.default_rng(seed)
    o = rng.normal(size=(n, 3))
    o = 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    tgt = rng.uniform(-0.6, 0.6, size=(n, 3))
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = upload
    return (mi.Point3f(f(o[:, 0]), f(o[:, 1]), f(o[:, 2])),
            mi.Vector3f(f(d[:, 0]), f(d[:, 1]), f(d[:, 2])), f(rng.random(n)))


def _sphere_sigma(res=16, s_max=30.0):
    c = (np.arange(res) + 0.5) / res * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return s_max / (1 + np.exp((np.sqrt(x * x + y * y + z * z) - 0.6) / 0.08))


def test_radiative_backprop_equals_plain_autodiff():
    """The RB adjoint pass must give the gradient of the primal march exactly."""
    model, params = _grad_model(_sphere_sigma(8), res=8, specular=False)
    integ = mi.load_dict({"type": "field_fit", "step_scale": 3.0, "transmittance_eps": 1e-9})
    integ.model = model
    o, d, jit = _rays(16)
    w_rgb = mi.Color3f(0.3, -0.5, 0.8)
    w_a = mi.Float(0.7)
    # reference: plain reverse-mode AD through an unrolled Python loop of the same samples
    # (chord cut into n = ceil(chord / step) equal segments, sample k at t0 + (k + jitter)·δ)
    step = integ.step_size()
    bbox = mi.ScalarBoundingBox3f([-1] * 3, [1] * 3)
    hit, t0, t1 = bbox.ray_intersect(mi.Ray3f(o, d))
    t0 = dr.fmax(t0, 0.0)
    hit &= t1 > t0
    n = dr.ceil((t1 - t0) / step)
    delta = (t1 - t0) / dr.maximum(n, 1.0)
    T, L, A = mi.Float(1.0), mi.Color3f(0.0), mi.Float(0.0)
    for k in range(int(np.ceil(2 * np.sqrt(3) / step)) + 1):
        act = hit & (k < n)
        sig, c, _ = model.sample(o + d * (t0 + (k + jit) * delta), -d, act)
        tr = dr.exp(-sig * delta)
        w = dr.select(act, T * (1 - tr), 0.0)
        L += w * c
        A += w
        T = dr.select(act, T * tr, T)
        dr.eval(L, A, T)  # small kernels: compiles fast
    L += T * mi.Color3f(model.background)
    dr.backward(dr.sum(dr.dot(w_rgb, L) + w_a * A))
    ref = {k: np.array(dr.grad(v)) for k, v in params.items()}
    for v in params.values():
        dr.clear_grad(v)
    model.set_params(params)  # fresh textures: the reference pass consumed the AD edges of the old ones
    with dr.suspend_grad():
        L2, A2 = integ.march(dr.ADMode.Primal, o, d, jit)
    np.testing.assert_allclose(np.array(L2), np.array(dr.detach(L)), rtol=1e-4, atol=1e-5)
    integ.march(dr.ADMode.Backward, o, d, jit, δL=w_rgb, δA=w_a, L_total=L2, A_total=A2)
    for k, v in params.items():
        g = np.array(dr.grad(v))
        assert np.abs(ref[k]).max() > 1e-3, k
        np.testing.assert_allclose(g, ref[k], rtol=2e-3, atol=2e-4 * np.abs(ref[k]).max(), err_msg=k)


def _ball_march(sigma, res, seed, spread):
    """A specular ball model, its ``field_fit`` integrator and 256 rays from a sphere of radius 3
    aimed at points of ``[-spread, spread]³`` (numpy ``rng`` returned for more draws)."""
    model, params = _grad_model(sigma, res=res, specular=True)
    integ = mi.load_dict({"type": "field_fit", "step_scale": 0.5, "normal_weight": 1.0})
    integ.model = model
    rng = np.random.default_rng(seed)
    o_np = rng.normal(size=(256, 3))
    o_np = 3.0 * o_np / np.linalg.norm(o_np, axis=1, keepdims=True)
    d_np = rng.uniform(-spread, spread, size=(256, 3)) - o_np
    d_np /= np.linalg.norm(d_np, axis=1, keepdims=True)
    f = upload
    o = mi.Point3f(*[f(o_np[:, i]) for i in range(3)])
    d = mi.Vector3f(*[f(d_np[:, i]) for i in range(3)])
    return model, params, integ, (o, d, f(rng.random(256))), rng, f

def test_support_range_compiles_once_for_every_support_shape():
    """The support's shape and scale enter :meth:`sample_range` as opaque values: supports of
    two resolutions (the stages of a fit) run the same kernel."""
    from npr_mi.field.occupancy import sample_support

    res = 16
    model, params, integ, (o, d, jit), _, _ = _ball_march(_sphere_sigma(res, 30.0), res, 6, 0.8)
    hashes, ranges = [], []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for n in (16, 24):
            c = (np.arange(n) + 0.5) / n * 2.0 - 1.0
            zz, yy, xx = np.meshgrid(c, c, c, indexing="ij")
            integ.set_support(sample_support(xx ** 2 + yy ** 2 + zz ** 2 < 0.5 ** 2))
            dr.kernel_history()  # reading clears it
            kr = integ.sample_range(o, d, jit)
            dr.eval(kr)
            hashes.append({k["hash"] for k in dr.kernel_history((dr.KernelType.JIT,))})
            ranges.append(np.array(kr[1]) - np.array(kr[0]))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert hashes[0] and hashes[1] == hashes[0]
    assert np.mean(ranges[0] > 0) > 0.2 and np.mean(ranges[1] > 0) > 0.2  # both supports met


def test_support_clipped_march_equals_full_chord():
    """Marching only the samples inside the support gives the full chord's values bit for bit
    and the same gradient on every texel that may hold density."""
    from npr_mi.field.occupancy import sample_support

    res = 16
    sigma = _sphere_sigma(res, 30.0)
    sigma[sigma < 1.0] = 0.0  # empty outside a ball: the support is a strict subset of the box
    model, params, integ, (o, d, jit), _, _ = _ball_march(sigma, res, 5, 1.0)  # aimed anywhere in the box
    texels = sigma > 0
    support = sample_support(texels)
    assert 0.05 < support.mean() < 0.9 and not np.array_equal(support, texels)
    out = {}
    for name, mask in (("full", None), ("support", support)):
        integ.set_support(mask)
        with dr.suspend_grad():
            kr = integ.sample_range(o, d, jit)
            L, A = integ.march(dr.ADMode.Primal, o, d, jit, k_range=kr)
        integ.march(dr.ADMode.Backward, o, d, jit, δL=mi.Color3f(0.3, -0.2, 0.5), δA=mi.Float(0.7),
                    L_total=L, A_total=A, δN=mi.Float(1.0), k_range=kr)
        out[name] = (np.array(L), np.array(A), np.array(kr[1] - kr[0]),
                     {k: np.array(dr.grad(v)).reshape(res, res, res, -1) for k, v in params.items()})
        for v in params.values():
            dr.clear_grad(v)
        model.set_params(params)
    (Lf, Af, nf, gf), (Ls, As, ns, gs) = out["full"], out["support"]
    assert np.array_equal(Lf, Ls) and np.array_equal(Af, As)
    assert 0.1 < (As > 0.5).mean() < 0.9  # rays hit and miss the ball
    assert np.maximum(ns, 0).sum() < 0.8 * nf.sum()  # fewer samples marched
    for k in gf:
        assert np.abs(gf[k]).max() > 1e-4, k
        where = texels if k == "sigma" else support
        np.testing.assert_allclose(gs[k][where], gf[k][where], rtol=1e-5,
                                   atol=1e-6 * np.abs(gf[k]).max(), err_msg=k)
    with pytest.raises(ValueError, match="mask"):
        integ.set_support(np.ones((4, 4), bool))


def test_one_march_kernel_for_every_grid_resolution():
    """The fit's primal and adjoint marches over grids of 16³ and 32³ are the same kernels (the
    grid's shape and voxel size enter as opaque values, the gradient scatters reduce locally
    at every size), so a new stage compiles neither; outside the block Dr.Jit's own scatter
    setting is back."""
    from npr_mi.jit import local_scatter_reductions

    default = dr.expand_threshold()
    hashes = []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for res in (16, 32):
            model = ShadingModel(Field([-1] * 3, [1] * 3, np.zeros((res,) * 3, np.float32)), LIGHTS,
                                 specular=True)
            grids = {"sigma": _sphere_sigma(res, 30.0)[..., None], "albedo": np.full((res,) * 3 + (3,), 0.5),
                     "roughness": np.full((res,) * 3 + (1,), 0.4)}
            params = {k: upload(v, mi.TensorXf) for k, v in grids.items()}  # aligned, as the fit's
            dr.enable_grad(*params.values())
            model.set_params(params)
            model.refresh_shadows(8)
            integ = mi.load_dict({"type": "field_fit", "step_scale": 1.0})
            integ.model = model
            rng = np.random.default_rng(res)
            o_np = 3.0 * np.array([0.3, -0.5, 0.8]) + rng.normal(0.0, 0.05, (256, 3))
            d_np = rng.uniform(-0.6, 0.6, (256, 3)) - o_np
            d_np /= np.linalg.norm(d_np, axis=1, keepdims=True)
            o, d, jit = upload(o_np, mi.Point3f), upload(d_np, mi.Vector3f), upload(rng.random(256))
            dr.kernel_history()  # drop what came before
            with local_scatter_reductions():
                assert dr.expand_threshold() == 0
                with dr.suspend_grad():
                    L, A = integ.march(dr.ADMode.Primal, o, d, jit)
                    dr.eval(L, A)
                integ.march(dr.ADMode.Backward, o, d, jit, δL=mi.Color3f(0.3, -0.2, 0.5), δA=mi.Float(0.7),
                            L_total=L, A_total=A)
                dr.eval(dr.grad(params["sigma"]))
            big = sorted((k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT),
                         key=lambda k: -k["operation_count"])[:2]  # the adjoint and primal marches
            hashes.append({k["hash"] for k in big})
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert dr.expand_threshold() == default
    assert len(hashes[0]) == 2 and hashes[0] == hashes[1]


def test_primal_end_sample_bounds_the_adjoint_march():
    """The primal's ``k_end`` (one past each ray's last evaluated sample) as the adjoint's range,
    with the rays in another order, gives the full range's gradients; it never exceeds ``k_hi``
    and stops short of it where the transmittance fell below ε."""
    res = 16
    sigma = _sphere_sigma(res, 30.0)
    model, params, integ, (o, d, jit), rng, f = _ball_march(sigma, res, 7, 0.6)
    δ_np = rng.uniform(-1.0, 1.0, size=(256, 4))  # per-ray adjoints: a permutation must carry them
    δL, δA = mi.Color3f(*[f(δ_np[:, i]) for i in range(3)]), f(δ_np[:, 3])
    with dr.suspend_grad():
        kr = integ.sample_range(o, d, jit)
        L, A, k_end = integ.march(dr.ADMode.Primal, o, d, jit, k_range=kr, return_end=True)
        L2, A2 = integ.march(dr.ADMode.Primal, o, d, jit, k_range=kr)
    assert np.array_equal(np.array(L), np.array(L2)) and np.array_equal(np.array(A), np.array(A2))
    lo, hi, end = np.array(kr[0]), np.array(kr[1]), np.array(k_end)
    assert np.all(end >= lo) and np.all(end <= np.maximum(hi, lo))
    assert np.mean(end < hi) > 0.2  # opaque rays stopped early
    grads = {}
    for name in ("range", "end"):
        if name == "range":
            integ.march(dr.ADMode.Backward, o, d, jit, δL=δL, δA=δA, L_total=L, A_total=A,
                        δN=mi.Float(1.0), k_range=kr)
        else:
            perm = mi.UInt32(rng.permutation(256).astype(np.uint32))
            g = lambda v: dr.gather(type(v), v, perm)  # noqa: E731
            integ.march(dr.ADMode.Backward, g(o), g(d), g(jit), δL=g(δL), δA=g(δA), L_total=g(L),
                        A_total=g(A), δN=mi.Float(1.0), k_range=(g(kr[0]), g(k_end)))
        grads[name] = {k: np.array(dr.grad(v)) for k, v in params.items()}
        for v in params.values():
            dr.clear_grad(v)
    for k in grads["range"]:
        gr, ge = grads["range"][k], grads["end"][k]
        assert np.abs(gr).max() > 1e-4, k
        np.testing.assert_allclose(ge, gr, rtol=1e-4, atol=1e-6 * np.abs(gr).max(), err_msg=k)


def test_extreme_sigma_gives_finite_values_and_gradients():
    rng = np.random.default_rng(0)
    vals = np.array([0.0, 1e-8, 1e4, 1e8, np.nan, np.inf, -np.inf], np.float32)
    sigma = rng.choice(vals, size=(16, 16, 16)).astype(np.float32)
    sigma[:, :4] = 5.0  # a constant-density block: zero gradient, fallback normals
    model, params = _grad_model(sigma, specular=True)
    for step_scale in (0.75, 1e3):  # a step larger than the box
        integ = mi.load_dict({"type": "field_fit", "step_scale": step_scale, "normal_weight": 1.0})
        integ.model = model
        o, d, jit = _rays(128, seed=3)
        # a ray missing the box and one grazing its face
        o = mi.Point3f(dr.concat([o.x, mi.Float(5.0, 1.0)]), dr.concat([o.y, mi.Float(5.0, 1.0)]),
                       dr.concat([o.z, mi.Float(0.0, -3.0)]))
        d = mi.Vector3f(dr.concat([d.x, mi.Float(0.0, 0.0)]), dr.concat([d.y, mi.Float(0.0, 0.0)]),
                        dr.concat([d.z, mi.Float(1.0, 1.0)]))
        jit = dr.concat([jit, mi.Float(0.5, 0.5)])
        with dr.suspend_grad():
            L, A = integ.march(dr.ADMode.Primal, o, d, jit)
        L_np, A_np = np.array(L), np.array(A)
        assert np.all(np.isfinite(L_np)) and np.all(np.isfinite(A_np))
        assert np.all((A_np >= 0) & (A_np <= 1 + 1e-6))
        np.testing.assert_allclose(L_np[:, -2], model.background, atol=1e-6)  # the miss sees background
        integ.march(dr.ADMode.Backward, o, d, jit, δL=mi.Color3f(1.0), δA=mi.Float(1.0),
                    L_total=L, A_total=A, δN=mi.Float(1.0))
        for k, v in params.items():
            assert np.all(np.isfinite(np.array(dr.grad(v)))), k
            dr.clear_grad(v)


def test_constant_ambient_casts_no_shadow_and_diffuse_has_no_lobe():
    m = ShadingModel(Field([-1] * 3, [1] * 3, np.ones((4, 4, 4), np.float32)),
                     [{"type": "constant", "radiance": [0.5] * 3}], specular=True)
    m.set_params({"sigma": mi.TensorXf(np.ones((4, 4, 4, 1), np.float32)),
                  "albedo": mi.TensorXf(np.ones((4, 4, 4, 3), np.float32))})
    assert m.shadow_keys() == [] and m.refresh_shadows() == 0.0 and m.shadow == {}
    # opt-in ambient occlusion: a grid in [0, 1], open space fully visible; inside a convex solid
    # the visibility of the nearest marched point (two voxels deep, most of its rays get out)
    m.field = Field([-1] * 3, [1] * 3, _sphere_sigma(16, 60.0))
    m.ambient_occlusion = True
    assert m.refresh_shadows(16) > 0 and set(m.shadow) == {"ao"}
    ao = np.array(m.shadow["ao"].tensor()).reshape(16, 16, 16)
    assert np.all((ao >= 0) & (ao <= 1)) and ao[0, 0, 0] > 0.95 and ao[8, 8, 8] > 0.5
    d = FitData(sphere_cameras(2, 4.5, 0.8, 8), np.zeros((2, 8, 8, 4), np.float32), LIGHTS,
                [-1] * 3, [1] * 3, diffuse_only=True)
    from npr_mi.fit.loop import _model_for

    model = _model_for(d, preset("default"), m.field)
    assert not model.specular and "roughness" not in model.needed_params()
    assert _model_for(d, preset("default"), m.field, specular=True).specular


# ----------------------------------------------------------------- fits ---
def test_fit_sphere_reduces_loss_and_recovers_shape(sphere_data):
    cfg = preset("fast", resolutions=(16, 32), iterations=(40, 40), batch_rays=2048)
    res = fit_field(sphere_data, cfg, seed=0)
    s0, s1 = res.stats
    assert s1["loss"] < 0.6 * s0["loss_first"]
    assert s1["psnr"] > 28.0
    assert res.field.roughness is None  # diffuse-only data: no roughness grid
    # held-out view: silhouette and depth against the analytic sphere
    cam = Camera(sphere_cameras(1, 4.5, np.radians(45), 32, seed=7)[0].c2w, 32, 32, np.radians(45))
    _, alpha = render_rgb(res.model, cam)
    gt_alpha = _render_sphere([cam], spp=4)[0, ..., 3]
    inter = np.sum((alpha > 0.5) & (gt_alpha > 0.5))
    union = np.sum((alpha > 0.5) | (gt_alpha > 0.5))
    assert inter / union > 0.9
    from npr_mi.field.march import render_aovs

    aov = render_aovs(res.field, cam, aovs=("depth", "opacity", "albedo"))
    o, dirs = cam.rays()
    b = np.sum(o * dirs, -1)
    disc = b * b - (np.sum(o * o, -1) - RADIUS ** 2)
    core = (disc > 0.2) & (aov["opacity"] > 0.5)
    t_gt = -b - np.sqrt(np.maximum(disc, 0))
    assert np.median(np.abs(aov["depth"][core] - t_gt[core]) / t_gt[core]) < 0.03  # ~1 voxel
    # known light: albedo comes out close to the truth on the visible surface
    np.testing.assert_allclose(np.median(aov["albedo"][core], axis=0), ALBEDO, atol=0.08)


def test_resume_equals_uninterrupted(sphere_data, tmp_path):
    cfg = _tiny()
    full = fit_field(sphere_data, cfg, seed=3, checkpoint=tmp_path / "a.ckpt.npz")
    ck = tmp_path / "b.ckpt.npz"
    part = fit_field(sphere_data, cfg, seed=3, checkpoint=ck, stop_after_stage=0)
    assert part.params["sigma"].shape[0] == 8 and ck.exists()
    with pytest.raises(ValueError, match="another config"):
        fit_field(sphere_data, cfg, seed=4, checkpoint=ck, resume=True)
    resumed = fit_field(sphere_data, cfg, seed=3, checkpoint=ck, resume=True)
    assert [s["stage"] for s in resumed.stats] == [0, 1]
    # several threads: float atomics change the last bits, so the fields agree within noise (bit for
    # bit with one thread: tests/test_fit_loop.py); what the fit promises is the same result
    assert abs(resumed.stats[-1]["psnr"] - full.stats[-1]["psnr"]) < 0.5
    occ_a, occ_b = full.params["sigma"] > 5.0, resumed.params["sigma"] > 5.0
    assert (occ_a & occ_b).sum() / (occ_a | occ_b).sum() > 0.97
    assert np.abs(resumed.params["albedo"] - full.params["albedo"]).mean() < 0.01
    # a different seed really gives a different field (the comparison above can fail)
    other = fit_field(sphere_data, cfg, seed=5)
    assert np.abs(other.params["sigma"] - full.params["sigma"]).max() > 1e-2


def test_frozen_parameters_are_not_optimised(sphere_data):
    cfg = _tiny(iterations=(3, 0), frozen=("albedo",))
    res = fit_field(sphere_data, cfg, seed=0)
    from npr_mi.fit.params import readable_texels

    reach = readable_texels(res.field.sigma)  # the field keeps the albedo a lookup can read
    assert reach.any() and np.all(res.params["albedo"] == 0.5) and np.all(res.field.albedo[reach] == 0.5)
    assert np.abs(res.params["sigma"] - fit_field(sphere_data, _tiny(iterations=(0, 0))).params["sigma"]).max() > 0


def test_unknown_lights_fit_an_environment(sphere_data):
    d = FitData(sphere_data.cameras, sphere_data.images, [], sphere_data.bbox_min,
                sphere_data.bbox_max, diffuse_only=True)
    res = fit_field(d, _tiny(iterations=(6, 6)), seed=0)
    assert set(res.params) >= {"env", "sun_dir", "sun_E"}
    assert res.params["env"].shape == (27,) and np.all(np.isfinite(res.params["env"]))
    assert "env" in res.field.meta and res.stats[-1]["psnr"] > 15


def test_checkpoint_path_and_config_validation(tmp_path):
    assert checkpoint_path(tmp_path / "f.npz").name == "f.npz.ckpt.npz"
    with pytest.raises(ValueError, match="preset"):
        preset("slow")
    with pytest.raises(ValueError, match="iterations"):
        FitConfig(resolutions=(8, 16), iterations=(1,))
    with pytest.raises(ValueError, match="weights.alpha"):
        FitConfig(weights=LossWeights(alpha=-1.0))
    with pytest.raises(ValueError, match="frozen"):
        FitConfig(frozen=("colour",))
    cfg = preset("quality")
    assert FitConfig.from_dict(cfg.to_dict()) == cfg
    assert preset("fast").resolutions[-1] < preset("default").resolutions[-1]
    with pytest.raises(ValueError, match="images"):
        FitData([], np.zeros((4, 4, 4)), [], [-1] * 3, [1] * 3)
    with pytest.raises(ValueError, match="cameras"):
        FitData([], np.zeros((1, 4, 4, 4)), [], [-1] * 3, [1] * 3)


# ------------------------------------------------- normals, refinement ---
def _angles_on_sphere(normal, res, lo, hi, r):
    """Mean angle (degrees) between a normal grid and the radial direction over a shell of voxels."""
    ax = lo[0] + (np.arange(res) + 0.5) * (hi[0] - lo[0]) / res
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    p = np.stack([x, y, z], -1)
    rad = np.linalg.norm(p, axis=-1)
    shell = np.abs(rad - r) < 1.5 * (hi[0] - lo[0]) / res
    radial = p[shell] / rad[shell][:, None]
    n = normal[shell]
    cos = np.sum(n * radial, -1) / np.maximum(np.linalg.norm(n, axis=-1), 1e-9)
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


def test_saturated_occupancy_normals_ignore_density_inside():
    res, r = 40, 0.6
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    ax = lo[0] + (np.arange(res) + 0.5) * 2.0 / res
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    rad = np.sqrt(x * x + y * y + z * z)
    h = 2.0 / res
    ramp = np.clip((r - rad) / (3 * h) + 0.5, 0.0, 1.0)  # a three-voxel ramp, as fits leave it
    # an opaque interior whose density the images do not constrain: 40 .. 200, blotchy
    from scipy import ndimage

    blot = ndimage.gaussian_filter(np.random.default_rng(0).normal(size=rad.shape), 1.5)
    inside = rad < r - 1.5 * h
    sigma = np.clip(80.0 * ramp + 40.0 * np.clip(blot / blot.std(), -1, 3) * inside, 0, None)
    raw = _angles_on_sphere(smoothed_normals(sigma, 1.5), res, lo, hi, r)
    sat = _angles_on_sphere(smoothed_normals(sigma, 1.5, sigma_sat=20.0), res, lo, hi, r)
    assert sat < 1.5, sat               # the ramp alone decides the normal (measured 0.65°)
    assert raw > 3.0 * sat, (raw, sat)  # the blotches bend raw-σ normals (measured 4.3°)
    with pytest.raises(ValueError, match="sigma_sat"):
        smoothed_normals(sigma, 1.0, sigma_sat=0.0)
    empty = smoothed_normals(np.zeros((6, 6, 6)), 1.0, sigma_sat=20.0)
    assert np.all(empty == 0.0)  # no gradient: zero entries (renderers fall back to −d)


def _assert_same_directions(a, b, max_deg):
    """The same normal grid up to ``max_deg``: zero entries agree, the rest point alike."""
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    np.testing.assert_array_equal(na > 0.5, nb > 0.5)
    on = na > 0.5
    cos = np.sum(a[on] * b[on], axis=-1) / (na[on] * nb[on])
    worst = np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0)))
    assert worst < max_deg, worst


def test_refine_stage_keeps_sigma_and_shades_with_the_normal_grid(sphere_data, tmp_path):
    cfg = _tiny(refine_iterations=4)
    ck = tmp_path / "r.ckpt.npz"
    part = fit_field(sphere_data, cfg, seed=2, checkpoint=ck, stop_after_stage=1)
    res = fit_field(sphere_data, cfg, seed=2, checkpoint=ck, resume=True)
    assert [s["kind"] for s in res.stats] == ["grid", "grid", "refine"]
    np.testing.assert_array_equal(res.params["sigma"], part.params["sigma"])  # σ frozen
    assert np.abs(res.params["albedo"] - part.params["albedo"]).max() > 1e-4  # albedo refitted
    from npr_mi.fit.hull import density_scale  # the saturation is stated in reference units

    expect = normal_grid(part.params["sigma"][..., 0], cfg, cfg.normal_grid_blur,
                         cfg.normal_sigma_sat * density_scale(sphere_data.bbox_min, sphere_data.bbox_max))
    np.testing.assert_array_equal(res.field.normal, expect)  # lr_normal 0: the grid stays fixed
    assert cfg.normal_filter_passes == 0 and res.field.meta["normal_source"] == "smoothed"  # fast-based
    assert shades_with_normal_grid(res.field) and res.model.use_normal_grid
    assert "normal" in res.model.needed_params()
    assert ShadingModel.from_field(res.field).use_normal_grid
    # uninterrupted run: the same field
    full = fit_field(sphere_data, cfg, seed=2)
    for k, v in full.params.items():
        if k == "normal":  # unit vectors derived from σ: compare directions (float atomics jitter σ)
            _assert_same_directions(res.params[k], v, max_deg=0.5)
            continue
        np.testing.assert_allclose(res.params[k], v, rtol=1e-3, atol=1e-3 * max(1.0, np.abs(v).max()),
                                   err_msg=k)
    # a learned grid (TensoIR-style) moves, stays finite, and is what the field stores
    learned = fit_field(sphere_data, cfg.replace(lr_normal=0.05), seed=2)
    assert np.all(np.isfinite(learned.field.normal))
    assert np.abs(learned.field.normal - expect).max() > 1e-3
    assert learned.field.meta["normal_source"] == "learned"
    # without the stage the fit shades with −∇σ
    plain = fit_field(sphere_data, _tiny(), seed=2)
    assert not shades_with_normal_grid(plain.field) and not plain.model.use_normal_grid
    with pytest.raises(ValueError, match="refine_iterations"):
        FitConfig(refine_iterations=-1)
    with pytest.raises(ValueError, match="refine_iterations"):
        FitConfig(refine_iterations=3, normal_grid_blur=0.0)
    with pytest.raises(ValueError, match="normal_sigma_sat"):
        FitConfig(normal_sigma_sat=0.0)
    with pytest.raises(ValueError, match="tv_every"):
        FitConfig(tv_every=0)
