"""Numerical stability of field lookups and AOV rendering: extreme densities, zero gradients,
degenerate rays and steps — every AOV and every gradient stays finite."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.field.grid import SIGMA_MAX, Field
from npr_mi.field.normals import safe_normalize
from npr_mi.field.march import AOVS, camera_rays, march, render_aovs, resolve

CAM = Camera(look_at((0.4, 1.5, 4.0)), 24, 24, np.radians(45))
EXTREMES = (0.0, 1e-8, 1e4, 1e8, np.nan, np.inf, -np.inf)


def _extreme_grid(res=16, seed=0):
    """A σ grid mixing every extreme value in blocks and at random voxels."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(0, 50, (res, res, res)).astype(np.float32)
    vals = np.array(EXTREMES, np.float32)
    idx = rng.random(s.shape) < 0.4
    s[idx] = rng.choice(vals, size=int(idx.sum()))
    s[:4, :4, :4] = np.nan      # a NaN block
    s[-4:, -4:, -4:] = np.inf   # an infinite block
    s[:4, -4:, :4] = 1e8
    return s


def _finite(d):
    for k, v in d.items():
        assert np.all(np.isfinite(v)), f"{k} has non-finite values"


def _field(sigma, **kw):
    res = sigma.shape[0]
    return Field((-1, -1, -1), (1, 1, 1), sigma,
                 albedo=kw.get("albedo", np.full(sigma.shape + (3,), 0.5, np.float32)),
                 roughness=kw.get("roughness", np.full(sigma.shape, 0.3, np.float32)))


@pytest.mark.parametrize("normals", ["gradient", "cubic"])
def test_extreme_densities_give_finite_aovs(normals):
    f = _field(_extreme_grid())
    f.update_occupancy()
    out = render_aovs(f, CAM, normals=normals)
    _finite(out)
    assert out["opacity"].min() >= 0 and out["opacity"].max() <= 1
    # the infinite/1e8 blocks and the dense random texels make most rays opaque
    assert (out["opacity"] > 0.99).mean() > 0.5
    fg = out["opacity"] > 1e-6
    n = np.linalg.norm(out["normal"][fg], axis=-1)
    assert np.allclose(n, 1.0, atol=1e-4)
    assert np.all(out["depth"][fg] > 0)


@pytest.mark.parametrize("value", EXTREMES)
def test_uniform_extreme_value(value):
    """A box filled with one extreme value: finite AOVs, defined normals, exact opacity."""
    s = np.full((8, 8, 8), value, np.float32)
    out = render_aovs(_field(s), CAM, normals="gradient")
    _finite(out)
    o, d = CAM.rays()
    sig = float(np.clip(np.nan_to_num(value, nan=0.0, posinf=SIGMA_MAX, neginf=0.0), 0, SIGMA_MAX))
    # chord of each ray through the box, computed independently with numpy slabs
    with np.errstate(divide="ignore", invalid="ignore"):
        t_a, t_b = (-1 - o) / d, (1 - o) / d
    t0 = np.max(np.minimum(t_a, t_b), -1)
    t1 = np.min(np.maximum(t_a, t_b), -1)
    chord = np.clip(t1 - np.maximum(t0, 0), 0, None)
    expect = 1 - np.exp(-sig * chord)
    term = expect < 1 - 1e-3  # rays stopped at T < 1e-3 may differ by up to 1e-3
    assert np.allclose(out["opacity"][term], expect[term], atol=2e-4)
    assert np.all(out["opacity"][~term] >= 1 - 1.5e-3)
    fg = out["opacity"] > 1e-6
    if fg.any():
        # constant density: ∇σ = 0 everywhere, so the normal falls back to −d (facing the camera)
        assert np.allclose(out["normal"][fg], -d[fg], atol=1e-4)
        # depth lies on the chord
        assert np.all(out["depth"][fg] >= t0[fg] - 1e-4) and np.all(out["depth"][fg] <= t1[fg] + 1e-4)
    assert np.all(out["normal"][~fg] == 0) and np.all(out["depth"][~fg] == 0)


def test_missing_and_grazing_rays_and_huge_step():
    f = _field(np.full((8, 8, 8), 5.0, np.float32))
    # rays: miss, graze an edge, touch a face tangentially, start inside, zero and NaN directions
    o = mi.Point3f(mi.Float([0, 1.0, 0.0, 0.0, 0.0, 0.0]), mi.Float([3, 1.0, 1.0, 0.0, 0.0, 0.0]),
                   mi.Float([4, 4.0, 4.0, 0.0, 4.0, 4.0]))
    d = mi.Vector3f(mi.Float([0, 0, 0, 0, 0, np.nan]), mi.Float([0, 0, 0, 0, 0, 0]),
                    mi.Float([-1, -1, -1, -1, 0, -1]))
    for step in (None, 1e-3, 5.0, 100.0):
        raw = march(f, o, d, AOVS, step=step, normals="gradient")
        vals = resolve(raw, d, AOVS)
        for k, v in vals.items():
            arr = np.array(v.numpy() if isinstance(v, mi.Float) else [c.numpy() for c in v])
            assert np.all(np.isfinite(arr)), (k, step)
        op = vals["opacity"].numpy()
        assert op[0] == 0 and op[4] == 0 and op[5] == 0      # miss, d = 0, d = NaN
        # starting at the centre, the chord is 1 → opacity 1 - e^-5 whatever the step
        assert abs(op[3] - (1 - np.exp(-5.0))) < 1e-4, step
        assert abs(vals["depth"].numpy()[3] - (1 - 6 * np.exp(-5)) / 5 / (1 - np.exp(-5))) < 1e-3


def test_step_larger_than_box_still_exact_for_constant_density():
    f = _field(np.full((8, 8, 8), 0.7, np.float32))
    out = render_aovs(f, CAM, aovs="opacity,depth", step=10.0)
    ref = render_aovs(f, CAM, aovs="opacity,depth", step=0.01)
    _finite(out)
    # homogeneous segments are exact: one segment per ray gives the same opacity and depth
    assert np.allclose(out["opacity"], ref["opacity"], atol=2e-5)
    assert np.allclose(out["depth"], ref["depth"], atol=2e-4)


def test_safe_normalize_zero_and_huge_vectors():
    v = mi.Vector3f(mi.Float([0, 1e-30, 3e38, np.inf, np.nan, 0]), mi.Float([0, 0, 3e38, 0, 0, 0]),
                    mi.Float([0, 0, 0, 0, 0, 1e-15]))
    dr.enable_grad(v)
    n, valid = safe_normalize(v, mi.Vector3f(0, 0, 1))
    dr.backward(dr.sum(n.x + n.y + n.z))
    nn = np.array([c.numpy() for c in n])
    g = np.array([c.numpy() for c in dr.grad(v)])
    assert np.all(np.isfinite(nn)) and np.all(np.isfinite(g))
    assert list(valid.numpy()) == [False, False, True, False, False, True]
    assert np.allclose(nn[:, 0], [0, 0, 1]) and np.allclose(nn[:, 2], [np.sqrt(0.5), np.sqrt(0.5), 0])
    assert np.allclose(nn[:, 5], [0, 0, 1])


def _grad_of(sigma, aovs=("opacity", "depth"), normals="gradient", step=None):
    f = _field(np.zeros_like(sigma))
    t = mi.TensorXf(np.ascontiguousarray(sigma[..., None]))
    dr.enable_grad(t)
    f.bind("sigma", t)
    cam = CAM.with_resolution(12)
    o, d, off = camera_rays(cam)
    raw = march(f, o, d, aovs, step=step, normals=normals)
    vals = resolve(raw, d, aovs)
    loss = mi.Float(0.0)
    for a in aovs:
        v = vals[a]
        loss += dr.sum(v) if isinstance(v, mi.Float) else dr.sum(v.x + 0.5 * v.y + 0.25 * v.z)
    dr.backward(dr.sum(loss))
    return dr.grad(t).numpy()[..., 0], {a: vals[a] for a in aovs}


@pytest.mark.parametrize("kind", ["extreme", "constant", "zero", "huge_step"])
def test_gradients_finite(kind):
    if kind == "extreme":
        s = _extreme_grid(12, seed=1)
    elif kind == "constant":
        s = np.full((12, 12, 12), 3.0, np.float32)
    elif kind == "zero":
        s = np.zeros((12, 12, 12), np.float32)
    else:
        s = np.random.default_rng(2).uniform(0, 2, (12, 12, 12)).astype(np.float32)
    g, vals = _grad_of(s, aovs=("opacity", "depth", "normal"), step=50.0 if kind == "huge_step" else None)
    assert np.all(np.isfinite(g)), kind
    for a, v in vals.items():
        arr = np.array(v.numpy() if isinstance(v, mi.Float) else [c.numpy() for c in v])
        assert np.all(np.isfinite(arr)), (kind, a)
    if kind in ("constant", "huge_step"):
        # σ matters for the opacity of rays through the box: a real, non-zero gradient
        assert np.abs(g).max() > 0


def test_gradient_matches_finite_difference():
    """d(Σ opacity)/dσ of one voxel agrees with a central finite difference (AD through the loop)."""
    rng = np.random.default_rng(3)
    s = rng.uniform(0.5, 2.0, (8, 8, 8)).astype(np.float32)
    g, _ = _grad_of(s, aovs=("opacity",))
    k = (4, 3, 4)
    h = 0.05
    def total(sig):
        f = _field(sig)
        return float(render_aovs(f, CAM.with_resolution(12), aovs="opacity")["opacity"].astype(np.float64).sum())
    sp, sm = s.copy(), s.copy()
    sp[k] += h
    sm[k] -= h
    fd = (total(sp) - total(sm)) / (2 * h)
    assert abs(fd) > 1e-3
    assert abs(g[k] - fd) < 0.05 * abs(fd) + 1e-4


def test_transmittance_does_not_underflow_into_nan():
    """σ·δ far beyond exp's range (1e8 · 0.06): opacity 1, finite depth/normal, finite gradient."""
    s = np.zeros((8, 8, 8), np.float32)
    s[2:6, 2:6, 2:6] = 1e8
    g, vals = _grad_of(s, aovs=("opacity", "depth", "normal"))
    assert np.all(np.isfinite(g))
    op = vals["opacity"].numpy()
    assert op.max() == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.isfinite(vals["depth"].numpy()))
