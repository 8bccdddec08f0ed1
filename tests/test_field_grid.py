"""Field grids: lookups, exact trilinear gradients, tensor bindings and normals."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.field.grid import SIGMA_MAX, Field, sanitize_sigma
from npr_mi.field.normals import eval_normal, face_forward, normal_from_gradient


def _pts(P):
    P = np.asarray(P, np.float32)
    return mi.Point3f(P[:, 0], P[:, 1], P[:, 2])


def _np(v):
    return np.stack([c.numpy() for c in v], -1) if not isinstance(v, mi.Float) else v.numpy()


@pytest.fixture
def rand_field():
    rng = np.random.default_rng(0)
    return Field((-1, -0.5, 0), (1, 1, 2), rng.random((5, 6, 7)).astype(np.float32) * 10)


def _trilinear_numpy(f, P):
    """Independent trilinear interpolation of f.sigma (clamped borders) in numpy."""
    z, y, x = f.sigma.shape
    u = (P - f.bbox_min) / f.extent * np.array([x, y, z]) - 0.5
    i0 = np.floor(u).astype(int)
    w = u - i0
    out = np.zeros(len(P))
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                ix = np.clip(i0[:, 0] + dx, 0, x - 1)
                iy = np.clip(i0[:, 1] + dy, 0, y - 1)
                iz = np.clip(i0[:, 2] + dz, 0, z - 1)
                wt = (w[:, 0] if dx else 1 - w[:, 0]) * (w[:, 1] if dy else 1 - w[:, 1]) * \
                     (w[:, 2] if dz else 1 - w[:, 2])
                out += wt * f.sigma[iz, iy, ix]
    return out


def test_sigma_lookup_matches_numpy_trilinear(rand_field):
    rng = np.random.default_rng(1)
    P = rng.uniform([-1, -0.5, 0], [1, 1, 2], (200, 3))
    got = rand_field.eval_sigma(_pts(P)).numpy()
    assert np.allclose(got, _trilinear_numpy(rand_field, P), rtol=1e-5, atol=1e-4)
    # outside the box: 0
    out = rand_field.eval_sigma(_pts([[1.5, 0, 1], [0, 0, -0.1]])).numpy()
    assert np.all(out == 0)


def test_trilinear_gradient_is_exact(rand_field):
    """Inside a voxel cell the gradient equals a central difference of the interpolant."""
    f = rand_field
    rng = np.random.default_rng(2)
    vs = f.voxel_size
    z, y, x = f.sigma.shape
    # random points strictly inside cells between voxel centres (avoid the cell faces)
    cell = rng.integers([0, 0, 0], [x - 1, y - 1, z - 1], (50, 3))
    frac = rng.uniform(0.2, 0.8, (50, 3))
    P = f.bbox_min + (cell + 0.5 + frac) * vs
    s, g = f.eval_sigma_grad(_pts(P))
    G = _np(g)
    h = 1e-3 * vs
    for a in range(3):
        e = np.zeros(3)
        e[a] = h[a]
        fd = (_trilinear_numpy(f, P + e) - _trilinear_numpy(f, P - e)) / (2 * h[a])
        assert np.allclose(G[:, a], fd, rtol=2e-3, atol=2e-2), a
    assert np.allclose(s.numpy(), f.eval_sigma(_pts(P)).numpy())


def test_central_difference_stencil_equals_seven_lookups(rand_field):
    """σ and its central differences from the shared 32-texel stencil equal seven
    ``eval_sigma`` lookups — values, the points one voxel beyond the box (σ = 0 there), the
    clamped border cells, and the gradients with respect to a bound σ tensor."""
    from npr_mi.field.normals import central_difference_gradient

    f = rand_field
    rng = np.random.default_rng(3)
    vs = f.voxel_size
    # anywhere in the box, and points within one voxel of its faces (border cells, and
    # neighbours that leave the box)
    P = np.concatenate([rng.uniform(f.bbox_min, f.bbox_max, (300, 3)),
                        rng.uniform(f.bbox_min, f.bbox_min + 1.2 * vs, (60, 3)),
                        rng.uniform(f.bbox_max - 1.2 * vs, f.bbox_max, (60, 3))])
    t = mi.TensorXf(np.asarray(f.sigma, np.float32)[..., None])
    dr.enable_grad(t)
    w = mi.Float(rng.uniform(-1, 1, len(P)).astype(np.float32))
    out = {}
    for name in ("stencil", "lookups"):
        f.bind("sigma", t)  # a fresh texture: the backward pass consumes the previous one's graph
        before = dict(f.lookups)
        if name == "stencil":
            s, g = f.eval_sigma_central(_pts(P))
            assert f.lookups["sigma_central"] == before.get("sigma_central", 0) + 1
            assert f.lookups["sigma"] == before.get("sigma", 0)  # no texture lookup
        else:
            s, g = f.eval_sigma(_pts(P)), central_difference_gradient(f, _pts(P))
        dr.backward(dr.sum(w * (s + 0.3 * g.x - 0.7 * g.y + 1.1 * g.z)))
        out[name] = (s.numpy(), _np(g), dr.grad(t).numpy().copy())
        dr.clear_grad(t)
    (s1, g1, d1), (s0, g0, d0) = out["stencil"], out["lookups"]
    np.testing.assert_allclose(s1, s0, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(g1, g0, rtol=1e-4, atol=1e-3)
    assert np.abs(g0).max() > 1.0 and np.any(g0 != 0)
    np.testing.assert_allclose(d1, d0, rtol=1e-4, atol=1e-4 * np.abs(d0).max())
    assert (np.abs(d0) > 0).mean() > 0.5  # most texels are read


def test_sanitize_and_extreme_texels():
    s = np.array([np.nan, -3, np.inf, -np.inf, 1e30, 2.0], np.float32).reshape(1, 2, 3)
    assert np.array_equal(sanitize_sigma(s).ravel(), [0, 0, SIGMA_MAX, 0, SIGMA_MAX, 2.0])
    f = Field((0, 0, 0), (3, 2, 1), s)
    P = np.array([[0.5, 0.5, 0.5], [1.5, 1.5, 0.5], [2.2, 0.7, 0.5]])
    v = f.eval_sigma(_pts(P)).numpy()
    assert np.all(np.isfinite(v)) and v[0] == 0 and v[1] == pytest.approx(SIGMA_MAX, rel=1e-6)


def test_bound_tensor_is_used_and_differentiable():
    s = np.ones((4, 4, 4), np.float32)
    f = Field((-1, -1, -1), (1, 1, 1), s)
    t = mi.TensorXf(np.full((4, 4, 4, 1), 3.0, np.float32))
    dr.enable_grad(t)
    f.bind("sigma", t)
    v = f.eval_sigma(_pts([[0.1, 0.2, 0.3]]))
    assert v.numpy()[0] == pytest.approx(3.0)
    dr.backward(dr.sum(v))
    g = dr.grad(t).numpy()
    assert g.sum() == pytest.approx(1.0, rel=1e-5) and (g > 0).sum() == 8
    f.bind("sigma", None)
    assert f.eval_sigma(_pts([[0.1, 0.2, 0.3]])).numpy()[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="sigma"):
        f.bind("sigma", mi.TensorXf(np.zeros((4, 4, 4, 2), np.float32)))
    with pytest.raises(ValueError, match="name"):
        f.bind("colour", t)


def test_invalidate_rebuilds_texture():
    f = Field((-1, -1, -1), (1, 1, 1), np.ones((4, 4, 4), np.float32))
    p = _pts([[0, 0, 0]])
    assert f.eval_sigma(p).numpy()[0] == pytest.approx(1.0)
    f.sigma[:] = 2.0
    f.invalidate()
    assert f.eval_sigma(p).numpy()[0] == pytest.approx(2.0)


def test_gradient_normals_of_a_planar_ramp():
    """σ increasing along a tilted direction: normal = −direction, in every mode."""
    f = Field((-1, -1, -1), (1, 1, 1), np.zeros((12, 12, 12), np.float32))
    a = np.array([0.3, -0.5, 0.8])
    a /= np.linalg.norm(a)
    f.sigma = (50 + 10 * f.voxel_centers() @ a).astype(np.float32)
    f.invalidate()
    P = np.random.default_rng(3).uniform(-0.5, 0.5, (30, 3))
    for mode in ("gradient", "cubic"):
        n = _np(eval_normal(f, _pts(P), mode=mode))
        assert np.allclose(n, -a, atol=2e-3), mode
    assert np.allclose(_np(f.eval_normal(_pts(P))), -a, atol=2e-3)  # auto → cubic


def test_normal_fallback_where_gradient_is_zero():
    f = Field((-1, -1, -1), (1, 1, 1), np.full((6, 6, 6), 7.0, np.float32))
    P = _pts([[0, 0, 0], [0.3, -0.2, 0.1], [5, 5, 5]])
    fb = mi.Vector3f(0, 0, 1)
    for mode in ("gradient", "cubic"):
        n = _np(eval_normal(f, P, fallback=fb, mode=mode))
        assert np.allclose(n, [[0, 0, 1]] * 3), mode
        n0 = _np(eval_normal(f, P, mode=mode))
        assert np.all(n0 == 0)


def test_normal_grid_mode_and_helpers():
    s = np.zeros((4, 4, 4), np.float32)
    nrm = np.zeros((4, 4, 4, 3), np.float32)
    nrm[..., 0] = 3.0
    f = Field((-1, -1, -1), (1, 1, 1), s, normal=nrm)
    n = _np(eval_normal(f, _pts([[0, 0, 0]])))
    assert np.allclose(n, [[1, 0, 0]])
    with pytest.raises(ValueError, match="normals"):
        eval_normal(Field((-1, -1, -1), (1, 1, 1), s), _pts([[0, 0, 0]]), mode="grid")
    nn, valid = normal_from_gradient(mi.Vector3f(mi.Float([0, 2]), 0, 0), mi.Vector3f(0, 1, 0))
    assert np.allclose(_np(nn), [[0, 1, 0], [-1, 0, 0]]) and list(valid.numpy()) == [False, True]
    ff = _np(face_forward(mi.Vector3f(0, 0, 1), mi.Vector3f(0, 0, 1)))
    assert np.allclose(ff, [[0, 0, -1]])


def test_field_validation():
    with pytest.raises(ValueError, match="sigma"):
        Field((0, 0, 0), (1, 1, 1), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="albedo"):
        Field((0, 0, 0), (1, 1, 1), np.zeros((4, 4, 4)), albedo=np.zeros((4, 4, 4)))
    with pytest.raises(ValueError, match="bbox"):
        Field((0, 0, 0), (1, 0, 1), np.zeros((4, 4, 4)))
    with pytest.raises(ValueError, match="bbox"):
        Field((0, 0, np.nan), (1, 1, 1), np.zeros((4, 4, 4)))
    with pytest.raises(ValueError, match="occupancy"):
        Field((0, 0, 0), (1, 1, 1), np.zeros((4, 4, 4)), occupancy=np.ones(4, bool))


def test_ray_box_hits_misses_and_degenerate_rays():
    f = Field((-1, -1, -1), (1, 1, 1), np.zeros((2, 2, 2), np.float32))
    o = mi.Point3f(mi.Float([0, 0, 3, 0, 0]), 0, mi.Float([4, 0, 4, 4, 4]))
    d = mi.Vector3f(0, 0, mi.Float([-1, -1, -1, 0, np.nan]))
    t0, t1, hit = f.ray_box(o, d)
    assert list(hit.numpy()) == [True, True, False, False, False]
    assert np.allclose(t0.numpy()[:2], [3, 0]) and np.allclose(t1.numpy()[:2], [5, 1])
    assert np.all(np.isfinite(t0.numpy())) and np.all(np.isfinite(t1.numpy()))


def test_empty_texels_receive_gradients_and_bad_bound_texels_are_sanitised():
    # projected descent on σ ≥ 0 must be able to grow density where it is 0 (carved or empty space)
    f = Field((-1, -1, -1), (1, 1, 1), np.zeros((4, 4, 4), np.float32))
    t = mi.TensorXf(np.zeros((4, 4, 4, 1), np.float32))
    dr.enable_grad(t)
    f.bind("sigma", t, sanitized=True)
    v = f.eval_sigma(_pts([[0.1, 0.2, 0.3]]))
    dr.backward(dr.sum(v))
    g = dr.grad(t).numpy()
    assert v.numpy()[0] == 0 and g.sum() == pytest.approx(1.0, rel=1e-5) and (g > 0).sum() == 8
    # an unsanitised tensor with NaN / inf / negative texels reads through clamp_sigma
    bad = np.full((4, 4, 4, 1), 2.0, np.float32)
    bad[1:3, 1:3, 1:3, 0] = [[[np.nan, -5.0], [np.inf, 1.0]], [[2.0, np.nan], [-np.inf, 3.0]]]
    t = mi.TensorXf(bad)
    dr.enable_grad(t)
    f.bind("sigma", t)
    v = f.eval_sigma(_pts([[0.0, 0.0, 0.0]]))
    dr.backward(dr.sum(v))
    ref = np.mean(np.clip(np.nan_to_num(bad[1:3, 1:3, 1:3, 0], nan=0.0, posinf=SIGMA_MAX, neginf=0.0), 0, SIGMA_MAX))
    assert v.numpy()[0] == pytest.approx(ref, rel=1e-5)
    assert np.all(np.isfinite(dr.grad(t).numpy()))
