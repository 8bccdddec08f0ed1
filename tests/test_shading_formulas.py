"""Closed-form checks of the NPR formulas (npr_mi.shading.formulas) against numpy references."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.shading import formulas as F

RNG = np.random.default_rng(1234)


def unit(a):
    a = np.asarray(a, np.float64)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def vec(a, cls=mi.Vector3f):
    a = np.asarray(a, np.float32).reshape(-1, 3)
    return cls(mi.Float(a[:, 0]), mi.Float(a[:, 1]), mi.Float(a[:, 2]))


def npy(x):
    a = np.array(x, dtype=np.float64)
    return a.T if a.ndim == 2 else a


def random_frames(n, front=False):
    """Random unit N, L, V (V on N's side when ``front``)."""
    nrm = unit(RNG.normal(size=(n, 3)))
    l = unit(RNG.normal(size=(n, 3)))
    v = unit(RNG.normal(size=(n, 3)))
    if front:
        v = np.where(np.sum(v * nrm, -1, keepdims=True) < 0, -v, v)
    return nrm, l, v


def ref_spec(nrm, l, v, ks, alpha, rough=None):
    h = l + v
    hn = np.linalg.norm(h, axis=-1, keepdims=True)
    h = np.where(hn > 1e-10, h / np.maximum(hn, 1e-30), 0.0)
    s = ks * np.maximum(np.sum(nrm * h, -1), 0.0) ** alpha
    if rough is not None:
        s = s * (1.0 - rough)
    return s


def run(fn, nrm, l, v, albedo, params, rough=None):
    r = None if rough is None else mi.Float(np.asarray(rough, np.float32))
    out = fn(vec(nrm), vec(l), vec(v), vec(albedo, mi.Color3f), params, r)
    return npy(out)


N = 512


@pytest.mark.parametrize("jit", [False, True])
def test_blinn_phong_closed_form(jit):
    nrm, l, v = random_frames(N)
    kd = RNG.uniform(0, 1, (N, 3))
    rough = RNG.uniform(0, 1, N)
    p = F.BlinnPhongParams(ambient=0.15, specular=0.7, shininess=20.0)
    got = run(F.blinn_phong, nrm, l, v, kd, F.as_jit(p) if jit else p, rough)
    ref = kd * (0.15 + np.maximum(np.sum(l * nrm, -1), 0))[:, None] \
        + ref_spec(nrm, l, v, 0.7, 20.0, rough)[:, None]
    np.testing.assert_allclose(got, ref, atol=2e-5)
    # without roughness: no (1 - r) factor
    got = run(F.blinn_phong, nrm, l, v, kd, p)
    ref = kd * (0.15 + np.maximum(np.sum(l * nrm, -1), 0))[:, None] + ref_spec(nrm, l, v, 0.7, 20.0)[:, None]
    np.testing.assert_allclose(got, ref, atol=2e-5)


def test_specular_only_is_the_specular_term():
    nrm, l, v = random_frames(N)
    kd = RNG.uniform(0, 1, (N, 3))
    p = F.SpecularParams(specular=0.9, shininess=8.0)
    got = run(F.specular_only, nrm, l, v, kd, p)
    np.testing.assert_allclose(got, np.repeat(ref_spec(nrm, l, v, 0.9, 8.0)[:, None], 3, 1), atol=2e-5)
    # Blinn-Phong minus its ambient and diffuse terms is specular-only
    bp = run(F.blinn_phong, nrm, l, v, kd, F.BlinnPhongParams(ambient=0.0, specular=0.9, shininess=8.0))
    diff = kd * np.maximum(np.sum(l * nrm, -1), 0)[:, None]
    np.testing.assert_allclose(bp - diff, got, atol=2e-5)


@pytest.mark.parametrize("preset", [F.GOOCH_1998, F.GOOCH_PAPER])
def test_gooch_closed_form(preset):
    nrm, l, v = random_frames(N)
    kd = RNG.uniform(0, 1, (N, 3))
    got = run(F.gooch, nrm, l, v, kd, F.as_jit(preset))
    t = (1 + np.sum(l * nrm, -1))[:, None] / 2
    cool = np.array([0, 0, preset.b]) + preset.alpha * kd
    warm = np.array([preset.y, preset.y, 0]) + preset.beta * kd
    np.testing.assert_allclose(got, t * warm + (1 - t) * cool, atol=2e-5)


def test_gooch_presets_values():
    assert (F.GOOCH_1998.b, F.GOOCH_1998.y, F.GOOCH_1998.alpha, F.GOOCH_1998.beta) == (0.4, 0.4, 0.2, 0.6)
    assert (F.GOOCH_PAPER.b, F.GOOCH_PAPER.y, F.GOOCH_PAPER.alpha, F.GOOCH_PAPER.beta) == (0.5, 0.25, 0.25, 0.55)
    assert F.GoochParams.preset("paper", specular=0.2).specular == 0.2
    with pytest.raises(ValueError, match="preset"):
        F.GoochParams.preset("nope")


def test_gooch_warm_faces_the_light():
    # L·N = 1 (facing the light) is the warm colour, L·N = -1 the cool one.
    nrm = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    l = np.array([[0, 0, 1.0], [0, 0, -1.0]])
    v = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    kd = np.full((2, 3), 0.5)
    got = run(F.gooch, nrm, l, v, kd, F.GOOCH_1998)
    lit, unlit = got
    np.testing.assert_allclose(lit, [0.4 + 0.3, 0.4 + 0.3, 0.3], atol=1e-6)   # (y, y, 0) + β k_d
    np.testing.assert_allclose(unlit, [0.1, 0.1, 0.4 + 0.1], atol=1e-6)      # (0, 0, b) + α k_d
    assert lit[0] > lit[2] and unlit[2] > unlit[0]  # warm: red > blue; cool: blue > red


def test_gooch_optional_highlight():
    nrm, l, v = random_frames(64)
    kd = RNG.uniform(0, 1, (64, 3))
    base = run(F.gooch, nrm, l, v, kd, F.GOOCH_PAPER)
    p = F.GoochParams.preset("paper", specular=0.5, shininess=10.0)
    rough = RNG.uniform(0, 1, 64)
    got = run(F.gooch, nrm, l, v, kd, p, rough)
    np.testing.assert_allclose(got - base, np.repeat(ref_spec(nrm, l, v, 0.5, 10.0, rough)[:, None], 3, 1),
                               atol=2e-5)


def _ndl_frames(ndl):
    """N = z, L with L·N exactly ``ndl`` in float32 (L = (sqrt(1 - c²), 0, c))."""
    c = np.asarray(ndl, np.float32)
    l = np.stack([np.sqrt(1 - c.astype(np.float64) ** 2), np.zeros_like(c), c], -1)
    nrm = np.tile([0, 0, 1.0], (len(c), 1))
    return nrm, l


def test_toon_default_two_bands_exact_threshold():
    ndl = np.array([-1.0, 0.0, 0.39999, 0.4, 0.40001, 1.0], np.float32)
    nrm, l = _ndl_frames(ndl)
    kd = np.tile([0.8, 0.4, 0.2], (len(ndl), 1))
    got = run(F.toon, nrm, l, nrm, kd, F.ToonParams())
    lvl = np.where(ndl >= np.float32(0.4), 1.0, 0.1)  # shadow = ambient·albedo, lit = albedo
    np.testing.assert_allclose(got, kd * lvl[:, None], atol=1e-7)
    assert np.allclose(got[3], kd[3])  # exactly at the threshold: the lit band


def test_toon_n_bands_at_and_between_thresholds():
    th, lv = (-0.2, 0.3, 0.7), (0.05, 0.3, 0.6, 1.0)
    p = F.ToonParams(thresholds=th, levels=lv)
    ndl = np.array([-1.0, -0.2, -0.19, 0.29, 0.3, 0.69, 0.7, 1.0], np.float32)
    nrm, l = _ndl_frames(ndl)
    kd = np.full((len(ndl), 3), 0.5)
    for params in (p, F.as_jit(p)):
        got = run(F.toon, nrm, l, nrm, kd, params)[:, 0] / 0.5
        np.testing.assert_allclose(got, [0.05, 0.3, 0.3, 0.3, 0.6, 0.6, 1.0, 1.0], atol=1e-6)
    # random L·N: the band is the number of thresholds <= L·N
    x = RNG.uniform(-1, 1, 256).astype(np.float32)
    nrm, l = _ndl_frames(x)
    got = run(F.toon, nrm, l, nrm, np.ones((256, 3)), p)[:, 0]
    idx = np.searchsorted(np.float32(th), x, side="right")
    np.testing.assert_allclose(got, np.float32(lv)[idx], atol=1e-6)


def test_toon_rim_and_spot():
    nrm, l, v = random_frames(N, front=True)
    kd = RNG.uniform(0, 1, (N, 3))
    rough = RNG.uniform(0, 1, N)
    p = F.ToonParams(rim=0.4, rim_power=3.0, specular=0.7, shininess=16.0, spot_threshold=0.3)
    got = run(F.toon, nrm, l, v, kd, p, rough)
    ndl = np.sum(l * nrm, -1)
    base = kd * np.where(ndl >= np.float32(0.4), 1.0, 0.1)[:, None]
    rim = 0.4 * np.clip(1 - np.sum(nrm * v, -1), 0, 1) ** 3
    lobe = ref_spec(nrm, l, v, 1.0, 16.0, rough)
    spot = np.where(lobe >= 0.3, 0.7, 0.0)
    near_edge = np.abs(lobe - 0.3) < 1e-4  # float32 rounding may flip the hard edge there
    ok = ~near_edge & (np.abs(ndl - 0.4) > 1e-5)
    np.testing.assert_allclose(got[ok], (base + (rim + spot)[:, None])[ok], atol=3e-5)
    assert np.any(spot[ok] > 0) and np.any(spot[ok] == 0)  # the spot is hard-edged: both values occur


EXTREME = [
    # (N, L, V): L·N ∈ {-1, 0, 1}, grazing views, L = -V (degenerate half vector)
    ((0, 0, 1), (0, 0, 1), (0, 0, 1)),
    ((0, 0, 1), (0, 0, -1), (0, 0, 1)),
    ((0, 0, 1), (1, 0, 0), (0, 0, 1)),
    ((0, 0, 1), (1, 0, 0), (-1, 0, 0)),
    ((0, 0, 1), (0.6, 0, 0.8), (-0.6, 0, -0.8)),
    ((0, 0, 1), (0, 1, 0), (0, 1, 0)),
    ((0, 1, 0), (0, 0, 1), (0, 0, -1)),
]


@pytest.mark.parametrize("shininess", [0.0, 1.0, 1000.0])
@pytest.mark.parametrize("rough", [0.0, 1.0])
def test_extremes_finite_and_correct(shininess, rough):
    nrm, l, v = (np.array([e[i] for e in EXTREME], np.float64) for i in range(3))
    kd = np.full((len(EXTREME), 3), 0.5)
    r = np.full(len(EXTREME), rough)
    styles = [
        (F.blinn_phong, F.BlinnPhongParams(specular=1.0, shininess=shininess)),
        (F.specular_only, F.SpecularParams(specular=1.0, shininess=shininess)),
        (F.gooch, F.GoochParams(specular=1.0, shininess=shininess)),
        (F.toon, F.ToonParams(rim=0.5, specular=1.0, shininess=shininess, spot_threshold=0.5)),
    ]
    for fn, p in styles:
        for params in (p, F.as_jit(p)):
            got = run(fn, nrm, l, v, kd, params, r)
            assert np.all(np.isfinite(got)), (fn.__name__, got)
    # the specular term: degenerate H (L = -V) gives 0 unless α = 0; roughness 1 kills it
    spec = run(F.specular_only, nrm, l, v, kd, F.SpecularParams(1.0, shininess), r)[:, 0]
    if rough == 1.0:
        assert np.all(spec == 0)
    else:
        expect = ref_spec(nrm, l, v, 1.0, shininess)
        if shininess == 0.0:
            expect = np.ones(len(EXTREME))  # 0^0 = 1 convention, also at the degenerate H
        np.testing.assert_allclose(spec, expect, atol=1e-6)


def test_gradients_finite_at_degenerate_inputs():
    nrm, l, v = (np.array([e[i] for e in EXTREME], np.float64) for i in range(3))
    n_j, l_j, v_j = vec(nrm), vec(l), vec(v)
    kd = mi.Color3f(0.5)
    for t in (n_j, l_j, v_j, kd):
        dr.enable_grad(t)
    p = F.as_jit(F.BlinnPhongParams(specular=1.0, shininess=1000.0))
    out = F.blinn_phong(n_j, l_j, v_j, kd, p) + F.toon(n_j, l_j, v_j, kd, F.ToonParams(rim=0.5, rim_power=0.5))
    dr.backward(dr.sum(out, axis=None))
    for t in (n_j, l_j, v_j, kd):
        g = npy(dr.grad(t))
        assert np.all(np.isfinite(g)), g
    # a zero vector normalises to the fallback without NaN
    z = F.safe_normalize(mi.Vector3f(0.0, 0.0, 0.0), mi.Vector3f(0, 0, 1))
    assert np.allclose(npy(z).ravel(), [0, 0, 1])


@pytest.mark.parametrize("cls,kw,name", [
    (F.BlinnPhongParams, {"shininess": -1.0}, "shininess"),
    (F.BlinnPhongParams, {"ambient": float("nan")}, "ambient"),
    (F.SpecularParams, {"specular": -0.1}, "specular"),
    (F.GoochParams, {"beta": -0.6}, "beta"),
    (F.ToonParams, {"thresholds": (0.5, 0.2), "levels": (0.1, 0.5, 1.0)}, "thresholds"),
    (F.ToonParams, {"thresholds": (0.2, 0.2), "levels": (0.1, 0.5, 1.0)}, "thresholds"),
    (F.ToonParams, {"thresholds": (0.2,), "levels": (0.1, 0.5, 1.0)}, "levels"),
    (F.ToonParams, {"spot_threshold": 2.0}, "spot_threshold"),
])
def test_bad_parameters_name_the_field(cls, kw, name):
    with pytest.raises(ValueError, match=f"^{name}"):
        cls(**kw)


def test_resolve_style_and_serialisation():
    name, fn, p = F.resolve_style("specular_only")
    assert name == "specular" and fn is F.specular_only and isinstance(p, F.SpecularParams)
    name, fn, p = F.resolve_style(F.GOOCH_PAPER)
    assert fn is F.gooch and p is F.GOOCH_PAPER
    assert F.ToonParams(thresholds="0.1, 0.5", levels=(0.1, 0.5, 1)).to_dict() == {
        "style": "toon", "thresholds": [0.1, 0.5], "levels": [0.1, 0.5, 1.0], "rim": 0.0,
        "rim_power": 4.0, "specular": 0.0, "shininess": 64.0, "spot_threshold": 0.5}
    with pytest.raises(ValueError, match="^style"):
        F.resolve_style("watercolour")
