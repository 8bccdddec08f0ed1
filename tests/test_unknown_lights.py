"""Fits with the lights hidden: the light regularisers, the stage-0 light estimate, the fitted
lights saved in the field, and `eval` / `render` with ``--light fitted``."""
import dataclasses
import json
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.cli import main
from npr_mi.data import DatasetConfig
from npr_mi.eval import evaluate
from npr_mi.field.io import load_field
from npr_mi.field.sh import sh_basis
from npr_mi.fit import fit, fit_data
from npr_mi.fit import losses
from npr_mi.fit.config import preset
from npr_mi.fit.params import estimate_lights
from npr_mi.fit.hull import hull_density, visual_hull
from npr_mi.shading.lights import SUN_NEAR_MAX, fitted_light

from helpers import sphere_dataset, sphere_scene_xml

#: The sun of helpers.sphere_scene_xml (the direction its light travels) and its irradiance.
SUN_TRAVEL = np.array([-0.4, -0.8, -0.45])
SUN_E = 3.0


def _grad(fn, x: np.ndarray):
    """Value and gradient of ``fn(mi.Float)`` at ``x`` by Dr.Jit's reverse mode."""
    v = mi.Float(x.astype(np.float32))
    dr.enable_grad(v)
    out = fn(v)
    dr.backward(out)
    return float(out[0]), np.array(dr.grad(v), np.float64)


def _fd(fn_np, x: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """Central finite differences of a float64 numpy function."""
    g = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (fn_np(x + e) - fn_np(x - e)) / (2 * h)
    return g


# --- loss terms against closed forms and finite differences -----------------------
def _negativity_np(env):
    Y = np.stack(sh_basis(losses.fibonacci_sphere(losses.ENV_DIRECTIONS), 2), -1)  # (n, 9)
    L = Y @ env.reshape(9, 3)  # (n, 3) radiance per direction
    return float(np.sum(np.mean(np.minimum(L, 0.0) ** 2, axis=0)))


def test_fibonacci_directions_are_unit_and_balanced():
    d = losses.fibonacci_sphere(64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.abs(d.mean(0)).max() < 0.02  # spread evenly: their mean is near the centre


def test_env_negativity_matches_closed_form_and_finite_differences():
    rng = np.random.default_rng(1)
    env = rng.normal(0.0, 0.6, 27)
    env[0:3] = 0.3  # a weak constant band: the higher bands make it negative somewhere
    val, g = _grad(lambda v: losses.env_negativity(v, 2), env)
    assert val > 1e-3
    assert val == pytest.approx(_negativity_np(env), rel=1e-4)
    np.testing.assert_allclose(g, _fd(_negativity_np, env), rtol=2e-3, atol=1e-5)
    # a constant positive environment emits everywhere: no penalty, no gradient
    pos = np.zeros(27)
    pos[0:3] = 1.0
    val0, g0 = _grad(lambda v: losses.env_negativity(v, 2), pos)
    assert val0 == 0.0 and np.all(g0 == 0.0)


def test_env_directional_is_band_energy_over_constant_band():
    rng = np.random.default_rng(2)
    env = rng.normal(0.0, 0.5, 27)
    c = env.reshape(9, 3)
    dc, hi = float(np.sum(c[0] ** 2)), float(np.sum(c[1:] ** 2))
    val, g = _grad(lambda v: losses.env_directional(v, 2), env)
    assert val == pytest.approx(hi / dc, rel=1e-4)
    # gradient-stopped denominator: d/dc_k = 2 c_k / |c_0|² for k >= 1, nothing on the constant band
    want = np.concatenate([np.zeros(3), 2.0 * c[1:].ravel() / dc])
    np.testing.assert_allclose(g, want, rtol=1e-4, atol=1e-6)
    # scale-free: the same ratio for a 1e6 times brighter environment
    assert float(losses.env_directional(mi.Float((1e6 * env).astype(np.float32)), 2)[0]) == \
        pytest.approx(hi / dc, rel=1e-4)


def test_env_directional_of_one_band_leaves_the_other_free():
    """A sky's gradient is band 1 (a hemisphere's band 2 is zero); a sun's lobe also fills band 2."""
    rng = np.random.default_rng(4)
    env = rng.normal(0.0, 0.5, 27)
    c = env.reshape(9, 3)
    dc = float(np.sum(c[0] ** 2))
    for bands, ks in (((1,), slice(1, 4)), ((2,), slice(4, 9))):
        val, g = _grad(lambda v: losses.env_directional(v, 2, bands=bands), env)
        assert val == pytest.approx(float(np.sum(c[ks] ** 2)) / dc, rel=1e-4)
        want = np.zeros((9, 3))
        want[ks] = 2.0 * c[ks] / dc
        np.testing.assert_allclose(g, want.ravel(), rtol=1e-4, atol=1e-6)
    # an environment of bands 0 and 1 only (a sky brighter at the zenith) costs nothing on band 2
    sky = np.zeros(27)
    sky[0:3], sky[3:6] = 1.0, 0.7
    assert _grad(lambda v: losses.env_directional(v, 2, bands=(2,)), sky)[0] == 0.0
    assert _grad(lambda v: losses.env_directional(v, 2, bands=(1,)), sky)[0] == pytest.approx(0.49)
    with pytest.raises(ValueError, match="bands"):
        losses.env_directional(mi.Float(env.astype(np.float32)), 2, bands=(3,))


def _chroma_np(t):
    t = t / np.max(np.abs(t))
    return float(np.sum((t - t.mean()) ** 2) / (t.mean() ** 2 + losses.LIGHT_EPS))


def _white_np(x):
    return _chroma_np(x[0:3]) + _chroma_np(x[27:30])  # the constant band and the sun, each


def test_white_balance_matches_closed_form_and_finite_differences():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(0.5, 2.0, 27), [1.0, 2.0, 3.5]])
    fn = lambda v: losses.light_white_balance(dr.gather(mi.Float, v, mi.UInt32(np.arange(27))),  # noqa: E731
                                              dr.gather(mi.Float, v, mi.UInt32(np.arange(27, 30))))
    val, g = _grad(fn, x)
    assert val > 0.05 and val == pytest.approx(_white_np(x), rel=1e-4)
    np.testing.assert_allclose(g, _fd(_white_np, x), rtol=2e-3, atol=1e-5)
    grey = np.concatenate([np.ones(27), [2.0, 2.0, 2.0]])
    assert _grad(fn, grey)[0] == pytest.approx(0.0, abs=1e-10)
    # a warm environment and a cool sun that add up to grey are still coloured lights
    x = np.concatenate([[1.0, 0.5, 0.2], np.zeros(24), [0.2, 0.7, 1.0]])
    assert _grad(fn, x)[0] == pytest.approx(_white_np(x), rel=1e-4) and _white_np(x) > 0.3


@pytest.mark.parametrize("scale", [0.0, 1e-30, 1e12])
def test_light_terms_stay_finite_on_zero_and_extreme_lights(scale):
    env = mi.Float((scale * np.linspace(-1, 1, 27)).astype(np.float32))
    sun = mi.Float((scale * np.array([1.0, 0.5, 0.0])).astype(np.float32))
    dr.enable_grad(env, sun)
    total = losses.env_directional(env, 2) + losses.light_white_balance(env, sun)
    dr.backward(total)
    assert np.isfinite(total[0])
    assert np.all(np.isfinite(np.array(dr.grad(env)))) and np.all(np.isfinite(np.array(dr.grad(sun))))
    assert np.isfinite(float(losses.env_negativity(env, 2)[0])) or scale > 1e10  # squares of 1e12 overflow
    with pytest.raises(ValueError, match="env"):
        losses.env_negativity(mi.Float([1.0, 2.0]), 2)


def test_fitted_light_from_sun_and_from_environment():
    sun = fitted_light({"sun_dir": [0.0, 2.0, 0.0]})
    assert sun.kind == "directional" and sun.vector == pytest.approx((0.0, -1.0, 0.0))
    env = np.zeros((9, 3))
    env[0] = 1.0
    env[3] = 0.5  # Y_11 ∝ x: brightest toward +x, so the light travels along -x
    got = fitted_light({"env": env.ravel().tolist()})
    assert got.vector == pytest.approx((-1.0, 0.0, 0.0))
    for meta in ({}, {"lights": [{"type": "directional"}]}, {"env": [1.0, 1.0, 1.0]}):
        with pytest.raises(ValueError, match="light: 'fitted'"):
            fitted_light(meta)


def test_specular_lobe_is_bounded_near_roughness_zero():
    from npr_mi.field.grid import Field
    from npr_mi.field.shading_model import SPEC_COS_MAX, ShadingModel, ggx_specular

    R = 8
    sigma = np.full((R, R, R), 50.0, np.float32)
    f = Field([-1, -1, -1], [1, 1, 1], sigma, albedo=np.full((R, R, R, 3), 0.5, np.float32),
              roughness=np.zeros((R, R, R), np.float32))
    m = ShadingModel(f, [{"type": "directional", "direction": [0, 0, -1], "irradiance": 3.0}], specular=True)
    # the normal of a uniform σ is undefined (the fallback ω_o): light, view and normal coincide
    p = mi.Point3f(0.1, 0.2, 0.3)
    wo = mi.Vector3f(0.0, 0.0, 1.0)
    peak = ggx_specular(wo, wo, wo, mi.Float(0.0), 0.04)
    assert float(peak[0]) > 50 * SPEC_COS_MAX  # what the bound guards against
    _, col, _ = m.sample(p, wo)
    c = np.array([col[0][0], col[1][0], col[2][0]])
    assert np.all(np.isfinite(c)) and c.max() <= 0.5 * 3.0 / math.pi + SPEC_COS_MAX * 3.0 + 1e-4
    assert c.max() > 0.9 * SPEC_COS_MAX * 3.0  # the clamped peak itself


# --- fits with the lights hidden ---------------------------------------------------
@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    root = tmp_path_factory.mktemp("hidden")
    ds = sphere_dataset(root, DatasetConfig(views=16, test_views=2, res=64, spp=4))
    cfg = preset("fast", resolutions=(16, 32), iterations=(25, 25), batch_rays=2048)
    out = root / "hidden.npz"
    fit(ds, out, config=cfg, hide_lights=True)
    known = root / "known.npz"
    fit(ds, known, config=cfg.replace(iterations=(2, 2)))
    return ds, out, known


def test_light_estimate_finds_the_sun(hidden):
    ds = hidden[0]
    data = fit_data(ds, hide_lights=True)
    hull = visual_hull(data.cameras, data.images[..., 3], data.bbox_min, data.bbox_max, 32, 0.5)
    est = estimate_lights(data, hull_density(hull, 40.0), 2, sun=True)
    toward = -SUN_TRAVEL / np.linalg.norm(SUN_TRAVEL)
    angle = math.degrees(math.acos(float(np.clip(est["sun_dir"] @ toward, -1, 1))))
    assert angle < 12.0, (est["sun_dir"], toward)
    # grey lights; the sun is the stronger part (the scene: E = 3 and ambient π·0.25; albedo 0.45 vs 0.5)
    assert np.ptp(est["sun_E"]) == 0 and 1.0 < est["sun_E"][0] < 6.0
    assert est["env"][0] > 0 and np.all(est["env"][3:] == 0)
    # black pixels: nothing to estimate from, no NaN -- the fit then starts from the fixed lights
    data.images[..., :3] = 0.0
    assert estimate_lights(data, hull_density(hull, 40.0), 2, sun=True) is None


def test_hidden_light_fit_saves_finite_lights(hidden):
    _, out, _ = hidden
    m = load_field(out).meta
    assert m["lights"] == []
    env, sun_dir, sun_E, near = (np.asarray(m[k]) for k in ("env", "sun_dir", "sun_E", "sun_near"))
    assert env.shape == (27,) and sun_dir.shape == (3,) and sun_E.shape == (3,) and near.shape == (1,)
    assert 0.0 <= near[0] <= SUN_NEAR_MAX and m["sun_light"]["type"] in ("directional", "point")
    from npr_mi.field.shading_model import ShadingModel

    model = ShadingModel.from_field(load_field(out))  # what eval --light fitted shades with
    assert model.sun_distance and "sun_near" in model.needed_params()
    got = model.sun_light()
    assert got["type"] == m["sun_light"]["type"]
    for k in set(got) - {"type"}:
        np.testing.assert_allclose(got[k], m["sun_light"][k], rtol=1e-5)
    assert np.all(np.isfinite(env)) and np.all(np.isfinite(sun_dir)) and np.all(np.isfinite(sun_E))
    assert np.linalg.norm(sun_dir) == pytest.approx(1.0, abs=1e-4) and np.all(sun_E >= 0)
    toward = -SUN_TRAVEL / np.linalg.norm(SUN_TRAVEL)
    assert sun_dir @ toward > math.cos(math.radians(25))  # still near the real sun after the fit


def test_evaluate_with_fitted_lights_differs_from_dataset_lights(hidden):
    ds, out, _ = hidden
    rep_d = evaluate(out, ds, max_views=1)
    rep_f = evaluate(out, ds, max_views=1, lights="fitted")
    assert rep_d["lights"] == rep_d["settings"]["lights"] == "dataset"
    assert rep_f["lights"] == rep_f["settings"]["lights"] == "fitted"
    assert np.isfinite(rep_f["psnr"]) and rep_f["psnr"] > 15.0
    assert rep_f["psnr"] != rep_d["psnr"]
    # the geometry and albedo AOVs do not depend on the lights
    assert rep_f["normal_mae_deg"] == rep_d["normal_mae_deg"] and rep_f["mask_iou"] == rep_d["mask_iou"]
    with pytest.raises(ValueError, match="lights: expected one of"):
        evaluate(out, ds, lights="sun")


def test_eval_verb_light_fitted(hidden, tmp_path, capsys):
    ds, out, _ = hidden
    rep = tmp_path / "r.json"
    assert main(["--quiet", "eval", str(out), str(ds), "--max-views", "1", "--light", "fitted",
                 "--json", str(rep)]) == 0
    assert "lights: fitted" in capsys.readouterr().out
    d = json.loads(rep.read_text())
    assert d["lights"] == "fitted" and d["settings"]["lights"] == "fitted"
    assert main(["--quiet", "eval", str(out), str(ds), "--max-views", "1", "--light", "dataset"]) == 0
    assert "lights: dataset" in capsys.readouterr().out
    # a dataset without lights.json: the fitted lights by default, and --light dataset refused
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(ds, bare)
    (bare / "lights.json").unlink()
    assert main(["--quiet", "eval", str(out), str(bare), "--max-views", "1"]) == 0
    assert "lights: fitted" in capsys.readouterr().out
    assert main(["--quiet", "eval", str(out), str(bare), "--max-views", "1", "--light", "dataset"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "argument --light: DATASET" in err[0]


def test_render_light_fitted_uses_the_fitted_sun(hidden, tmp_path):
    _, out, _ = hidden
    field = load_field(out)
    sun = np.asarray(field.meta["sun_dir"], np.float64)
    sun /= np.linalg.norm(sun)
    saved = field.meta["sun_light"]  # the fit's sun: directional, or a point light that came near
    d = tmp_path / "r"
    assert main(["--quiet", "render", str(out), "--style", "gooch", "--light", "fitted", "--views", "orbit:1",
                 "--res", "24", "--out", str(d)]) == 0
    spec = json.loads((d / "render.json").read_text())["light"]
    kind, vec = spec.split(":")
    vec = np.array([float(x) for x in vec.split(",")])
    if saved["type"] == "directional":
        assert kind == "dir"
        np.testing.assert_allclose(vec, -sun, atol=1e-6)
    else:  # at c + ω R / u, in the direction of the fitted sun from the box's centre
        assert kind == "point"
        np.testing.assert_allclose(vec, saved["position"], rtol=1e-6)
        c = 0.5 * (field.bbox_min + field.bbox_max)
        toward = (vec - c) / np.linalg.norm(vec - c)
        np.testing.assert_allclose(toward, sun, atol=1e-5)
        u = field.meta["sun_near"][0]
        assert np.linalg.norm(vec - c) == pytest.approx(0.5 * np.linalg.norm(field.bbox_max - field.bbox_min) / u,
                                                        rel=1e-5)
    # a different light gives a different picture
    d2 = tmp_path / "h"
    assert main(["--quiet", "render", str(out), "--style", "gooch", "--views", "orbit:1", "--res", "24",
                 "--out", str(d2)]) == 0
    from npr_mi.images import read_png

    assert np.abs(read_png(d / "gooch_000.png") - read_png(d2 / "gooch_000.png")).max() > 0.05


def test_light_fitted_without_fitted_lights_is_one_line_error(hidden, tmp_path, capsys):
    ds, _, known = hidden
    d = tmp_path / "r"
    assert main(["--quiet", "render", str(known), "--light", "fitted", "--out", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("npr-mi: error: argument --light: FIT") and "hide-lights" in err[0]
    assert not d.exists() or not any(d.iterdir())
    # a known-light field carries the lights it was fitted with: eval --light fitted shades with them
    rep = evaluate(known, ds, max_views=1, lights="fitted")
    assert rep["lights"] == "fitted" and rep["psnr"] == pytest.approx(evaluate(known, ds, max_views=1)["psnr"])


def _band_energy(path) -> tuple:
    c = np.asarray(load_field(path).meta["env"]).reshape(9, 3)
    e = (c ** 2).sum(1)
    return e[1:4].sum() / e[0], e[4:].sum() / e[0]


def test_env_gradient_weight_reaches_the_fit(hidden, tmp_path):
    """The fitting presets leave band 1 free (the fit uses it); a large ``env_gradient`` holds it."""
    ds, out, _ = hidden
    cfg = preset("fast", resolutions=(16, 32), iterations=(25, 25), batch_rays=2048)
    held = tmp_path / "held.npz"
    fit(ds, held, config=cfg.replace(weights=dataclasses.replace(cfg.weights, env_gradient=100.0)),
        hide_lights=True)
    free_b1, _ = _band_energy(out)
    held_b1, held_b2 = _band_energy(held)
    assert preset("fast").weights.env_gradient == 0.0 and free_b1 > 1e-3
    assert held_b1 < 0.05 * free_b1 and np.isfinite(held_b2)


# --- a fitted sun that may come near ------------------------------------------------
def _near_sun_models(u: float, sigma=None):
    """A model with a fitted sun of nearness ``u`` (no environment) and one with the dataset
    light that sun stands for, over the same field."""
    from npr_mi.field.grid import Field
    from npr_mi.field.shading_model import ShadingModel
    from npr_mi.shading.lights import sun_light_dict

    lo, hi = np.array([-1.0, -0.6, -0.8]), np.array([1.2, 0.9, 0.7])
    if sigma is None:
        sigma = np.zeros((6, 8, 10), np.float32)
    f = Field(lo, hi, sigma, albedo=np.full(sigma.shape + (3,), 0.5, np.float32))
    w = np.array([0.3, 0.8, -0.5]) / np.linalg.norm([0.3, 0.8, -0.5])
    E = np.array([2.0, 2.5, 3.0])
    fitted = ShadingModel(f, [], fit_sun=True, sun_distance=True)
    fitted.set_params({"env": mi.Float(np.zeros(27, np.float32)), "sun_dir": mi.Float(w.astype(np.float32)),
                       "sun_E": mi.Float(E.astype(np.float32)), "sun_near": mi.Float([u])})
    light = sun_light_dict(w, E, u, lo, hi)
    return fitted, ShadingModel(f, [light]), light, (lo, hi, w, E)


@pytest.mark.parametrize("u", [0.0, 0.3, 0.8])
def test_near_sun_shades_as_the_light_it_stands_for(u):
    fitted, known, light, (lo, hi, w, E) = _near_sun_models(u)
    assert light["type"] == ("directional" if u == 0 else "point")
    rng = np.random.default_rng(1)
    P = rng.uniform(lo, hi, (200, 3))
    N = rng.normal(size=(200, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    p = mi.Point3f(*(mi.Float(P[:, k].astype(np.float32)) for k in range(3)))
    n = mi.Vector3f(*(mi.Float(N[:, k].astype(np.float32)) for k in range(3)))
    a = np.array(dr.ravel(fitted.diffuse_light(p, n))).reshape(-1, 3)
    b = np.array(dr.ravel(known.diffuse_light(p, n))).reshape(-1, 3)
    np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-6)
    # by hand: E (d / |L − p|)² max(n·l, 0) / π, the light at c + ω R / u
    c, R = 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo)
    if u > 0:
        L = c + w * R / u
        v = L - P
        r = np.linalg.norm(v, axis=1, keepdims=True)
        ref = E * (R / u) ** 2 / r ** 2 * np.maximum((N * v / r).sum(1, keepdims=True), 0) / math.pi
        np.testing.assert_allclose(a, ref, rtol=2e-4, atol=1e-6)
        assert np.ptp(a[:, 0] / np.maximum((N * v / r).sum(1), 1e-3)[:, None].ravel()) > 0  # varies over the box
        assert light["intensity"] == pytest.approx(list(E * (R / u) ** 2))
    # the saved light round-trips into the NPR light
    meta = {"sun_dir": w.tolist(), "sun_E": E.tolist(), "sun_near": [u], "sun_light": light}
    got = fitted_light(meta)
    if u == 0:
        assert got.kind == "directional" and got.vector == pytest.approx(tuple(-w))
    else:
        assert got.kind == "point" and got.vector == pytest.approx(tuple(light["position"]))


def test_near_sun_shadows_and_gradients():
    # a slab of density between the box's centre and the light: the near sun's shadow grid is
    # the point light's; at u = 0 the gradient in u is finite and off-centre points feel it
    sigma = np.zeros((6, 8, 10), np.float32)
    sigma[:, 6:, :] = 60.0  # the top rows (+y), toward ω = (0.3, 0.8, −0.5)
    fitted, known, light, _ = _near_sun_models(0.5, sigma)
    fitted.refresh_shadows(16)
    known.refresh_shadows(16)
    a = np.array(fitted.shadow["sun"].tensor()).ravel()
    b = np.array(known.shadow[0].tensor()).ravel()
    assert a.min() < 0.1 and a.max() > 0.9  # the slab casts a shadow
    np.testing.assert_allclose(a, b, atol=1e-4)
    far, _, _, _ = _near_sun_models(0.0, sigma)
    far.refresh_shadows(16)
    assert np.abs(np.array(far.shadow["sun"].tensor()).ravel() - a).max() > 0.05  # the directions differ
    # gradient in u at u = 0
    u = mi.Float([0.0])
    dr.enable_grad(u)
    far.set_param("sun_near", u)
    P = np.array([[0.9, -0.5, 0.6], [-0.8, 0.8, -0.7]])
    p = mi.Point3f(*(mi.Float(P[:, k].astype(np.float32)) for k in range(3)))
    n = mi.Vector3f(0.0, 1.0, 0.0)
    D = far.diffuse_light(p, n)
    dr.backward(dr.sum(D[0] * mi.Float([1.0, -1.0])))
    g = float(dr.grad(u)[0])
    assert math.isfinite(g) and abs(g) > 1e-3


def test_hidden_fit_brings_a_point_light_near_and_the_weight_holds_a_sun_far(hidden, tmp_path):
    """A sphere lit by a point light 2.5 from its centre: the hidden-light fit's sun comes near,
    toward the light; on the sun-lit sphere a large ``weights.sun_near`` keeps the sun at infinity."""
    from npr_mi.data import make_dataset

    xml = sphere_scene_xml().replace(
        '<emitter type="directional"><vector name="direction" value="-0.4, -0.8, -0.45"/>\n'
        '        <rgb name="irradiance" value="3, 3, 3"/></emitter>',
        '<emitter type="point"><point name="position" value="1.0, 2.0, 1.125"/>\n'
        '        <rgb name="intensity" value="20, 20, 20"/></emitter>')
    assert 'type="point"' in xml
    (tmp_path / "point.xml").write_text(xml)
    ds = make_dataset(tmp_path / "point.xml", tmp_path / "ds", DatasetConfig(views=16, test_views=2, res=64, spp=4),
                      lines=False)
    cfg = preset("fast", resolutions=(16, 32), iterations=(25, 25), batch_rays=2048)
    out = tmp_path / "near.npz"
    fit(ds, out, config=cfg, hide_lights=True)
    m = load_field(out).meta
    light = np.array([1.0, 2.0, 1.125])
    assert m["sun_light"]["type"] == "point" and m["sun_near"][0] > 0.15  # the true nearness is 0.59 (50 steps reach ~0.25)
    pos = np.asarray(m["sun_light"]["position"])
    cos = pos @ light / (np.linalg.norm(pos) * np.linalg.norm(light))
    assert cos > math.cos(math.radians(15)) and 0.5 < np.linalg.norm(pos) / np.linalg.norm(light) < 3.0
    # the sun-lit sphere: the weight holds the sun far
    held = tmp_path / "far.npz"
    fit(hidden[0], held, config=cfg.replace(weights=dataclasses.replace(cfg.weights, sun_near=100.0)),
        hide_lights=True)
    assert load_field(held).meta["sun_near"][0] < 0.01


def test_fitted_lights_text_names_the_light_found():
    from npr_mi.field.sh import constant_radiance, constant_radiance_coeffs
    from npr_mi.shading.lights import fitted_lights_text, sun_light_dict

    env = constant_radiance_coeffs((0.2, 0.3, 0.4), 2).ravel()
    np.testing.assert_allclose(constant_radiance(env), (0.2, 0.3, 0.4), rtol=1e-6)
    far = {"sun_dir": [0.0, 2.0, 0.0], "sun_E": [3.0, 3.0, 3.0], "env": env.tolist()}
    assert fitted_lights_text(far) == "fitted lights: sun toward (0, 1, 0), irradiance 3; ambient 0.3"
    near = dict(far, sun_near=[0.5], sun_light=sun_light_dict([0, 1, 0], [3, 3, 3], 0.5, [-1] * 3, [1] * 3))
    # R = √3, d = R / u = 2√3: at (0, 3.46, 0), intensity 3 d² = 36
    assert fitted_lights_text(near) == "fitted lights: point light at (0, 3.46, 0), intensity 36; ambient 0.3"
    assert fitted_lights_text({"lights": [{"type": "directional"}]}) is None  # known lights: nothing fitted


def test_fit_verb_prints_the_fitted_lights(hidden, tmp_path, capsys):
    ds = hidden[0]
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"resolutions": [16], "iterations": [10], "batch_rays": 1024}))
    out = tmp_path / "f.npz"
    assert main(["--quiet", "fit", str(ds), str(out), "--preset", "fast", "--hide-lights", "--config", str(cfg)]) == 0
    lines = capsys.readouterr().out.splitlines()
    from npr_mi.shading.lights import fitted_lights_text

    text = fitted_lights_text(load_field(out).meta)
    assert text.startswith("fitted lights: ") and text in lines and lines[-1] == f"wrote {out}"
    assert main(["--quiet", "fit", str(ds), str(tmp_path / "k.npz"), "--preset", "fast", "--config", str(cfg)]) == 0
    assert not any(l.startswith("fitted lights") for l in capsys.readouterr().out.splitlines())  # known lights
