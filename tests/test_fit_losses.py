"""Each loss term of the fit against a closed form or central finite differences (numpy, float64)."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.fit import losses
from npr_mi.jit import local_scatter_reductions, upload

RNG = np.random.default_rng(0)


def _f(a):
    return mi.Float(np.ascontiguousarray(a, np.float32))


def _c3(a):
    return mi.Color3f(*[_f(a[:, k]) for k in range(3)])


def _grad3(v):
    return np.stack([np.array(dr.grad(v)[k]) for k in range(3)], -1)


def _fd(fun, x, h=1e-6):
    """Central finite differences of a scalar numpy function of an array (float64)."""
    g = np.zeros_like(x, np.float64)
    flat = x.reshape(-1)
    for i in range(flat.size):
        a, b = flat.copy(), flat.copy()
        a[i] += h
        b[i] -= h
        g.reshape(-1)[i] = (fun(a.reshape(x.shape)) - fun(b.reshape(x.shape))) / (2 * h)
    return g


def test_photometric_l1_value_and_gradient():
    B = 40
    L = RNG.uniform(0, 1, (B, 3))
    t = RNG.uniform(0, 1, (B, 3))
    Lj = _c3(L)
    dr.enable_grad(Lj)
    v = losses.photometric_l1(Lj, _c3(t))
    dr.backward(v)
    assert v[0] == pytest.approx(np.abs(L - t).sum(1).mean() / 3.0, rel=1e-5)
    np.testing.assert_allclose(_grad3(Lj), np.sign(L - t) / (3 * B), rtol=1e-5)  # d|x|/dx = sign x


def test_alpha_l1_value_and_gradient():
    B = 50
    A = RNG.uniform(0, 1, B)
    a = (RNG.uniform(0, 1, B) > 0.5).astype(np.float64)
    Aj = _f(A)
    dr.enable_grad(Aj)
    v = losses.alpha_l1(Aj, _f(a))
    dr.backward(v)
    assert v[0] == pytest.approx(np.abs(A - a).mean(), rel=1e-5)
    np.testing.assert_allclose(np.array(dr.grad(Aj)), np.sign(A - a) / B, rtol=1e-5)


def test_opacity_entropy_value_and_gradient():
    eps = losses.ENTROPY_EPS
    A = np.concatenate([RNG.uniform(0.01, 0.99, 30), [0.0, 1.0, 0.5, 1e-6]])
    B = len(A)

    def H(x):
        x = np.clip(x, eps, 1 - eps)
        return np.mean(-(x * np.log(x) + (1 - x) * np.log(1 - x)))

    Aj = _f(A)
    dr.enable_grad(Aj)
    v = losses.opacity_entropy(Aj)
    dr.backward(v)
    assert v[0] == pytest.approx(H(A), rel=1e-5)
    g = np.array(dr.grad(Aj))
    inner = (A > 1e-3) & (A < 1 - 1e-3)
    # closed form inside the clip: dH/da = ln((1 − a) / a) / B; zero where the clip holds
    np.testing.assert_allclose(g[inner], np.log((1 - A[inner]) / A[inner]) / B, rtol=1e-3)
    np.testing.assert_allclose(g[inner], _fd(H, A)[inner], rtol=1e-3)
    assert np.all(g[~inner & ((A <= eps) | (A >= 1 - eps))] == 0.0)
    assert losses.opacity_entropy(_f([0.5]))[0] == pytest.approx(np.log(2), rel=1e-6)


def test_total_variation_over_pairs_touching_a_mask_equals_the_whole_grid():
    """Where the grid is zero outside the mask, the pair-restricted TV has the whole grid's
    value and gradient; pairs of two voxels outside the mask are left out."""
    rng = np.random.default_rng(4)
    mask = np.zeros((6, 7, 5), bool)
    mask[1:4, 2:6, 1:3] = True
    g = np.where(mask[..., None], rng.normal(size=(6, 7, 5, 2)), 0.0).astype(np.float32)
    vals, grads = [], []
    for pairs in (None, losses.tv_pairs(mask)):
        t = mi.TensorXf(np.ascontiguousarray(g))
        dr.enable_grad(t)
        v = losses.total_variation(t, pairs)
        dr.backward(v)
        vals.append(float(v[0]))
        grads.append(np.array(dr.grad(t)).reshape(g.shape))
    assert vals[0] > 0.1
    assert vals[1] == pytest.approx(vals[0], rel=1e-5)
    np.testing.assert_allclose(grads[1], grads[0], rtol=1e-5, atol=1e-7)
    # a grid that is not zero outside the mask: the pairs outside it are not counted
    t = mi.TensorXf(np.ascontiguousarray(g + np.where(mask[..., None], 0.0, rng.normal(size=g.shape)).astype(np.float32)))
    assert float(losses.total_variation(t, losses.tv_pairs(mask))[0]) < float(losses.total_variation(t)[0])
    with pytest.raises(ValueError, match="pairs"):
        losses.total_variation(mi.TensorXf(np.zeros((4, 4, 4, 1), np.float32)), losses.tv_pairs(mask))


def test_total_variation_over_pairs_compiles_once_for_every_grid_size():
    """The pair-restricted TV (value and gradient) of grids of two sizes runs the same kernels:
    the axis strides and the mean's scale enter as opaque values, so a new fit stage compiles
    no TV kernel."""
    rng = np.random.default_rng(5)
    hashes = []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for res in (6, 9):
            mask = rng.random((res, res, res)) < 0.3
            t = upload(rng.normal(size=(res, res, res, 3)), mi.TensorXf)  # aligned, as the fit's
            pairs = losses.tv_pairs(mask)
            dr.enable_grad(t)
            dr.eval(t, *[a[0] for a in pairs["axes"]])
            dr.kernel_history()  # reading clears it
            with local_scatter_reductions():  # as the fit's steps
                v = losses.total_variation(t, pairs, eps=losses.TV_L1_EPS)
                dr.backward(v)
                dr.eval(dr.grad(t))
            assert float(v[0]) > 0.0
            hashes.append({k["hash"] for k in dr.kernel_history((dr.KernelType.JIT,))})
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert hashes[0] and hashes[1] == hashes[0]


def test_total_variation_value_and_gradient():
    x = RNG.normal(size=(3, 4, 5, 2))

    def tv(a):
        return sum(np.mean(np.diff(a, axis=ax) ** 2) for ax in range(3))

    t = mi.TensorXf(np.ascontiguousarray(x, np.float32))
    dr.enable_grad(t)
    v = losses.total_variation(t)
    dr.backward(v)
    assert v[0] == pytest.approx(tv(x), rel=1e-5)
    g = np.array(dr.grad(t)).reshape(x.shape)
    np.testing.assert_allclose(g, _fd(tv, x), rtol=1e-3, atol=1e-6)
    # a constant grid has no variation; a ramp along x has (Δ)² per pair
    assert losses.total_variation(mi.TensorXf(np.full((4, 4, 4, 1), 3.0, np.float32)))[0] == 0.0
    ramp = np.broadcast_to(np.arange(4, dtype=np.float32)[None, None, :, None] * 0.5, (4, 4, 4, 1))
    assert losses.total_variation(mi.TensorXf(np.ascontiguousarray(ramp)))[0] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="Z, Y, X, C"):
        losses.total_variation(mi.TensorXf(np.zeros((4, 4, 4), np.float32)))


def test_l1_total_variation_value_gradient_and_step_against_ramp():
    """The Charbonnier TV matches its numpy formula (value, gradient, over pairs), is finite
    at zero differences, and costs a sharp step as much as a ramp of the same rise, where the
    squared TV costs the step far more: the prior that lets albedo keep texture edges."""
    eps = 1e-2
    x = RNG.normal(size=(3, 4, 5, 2))

    def tv1(a):
        return sum(np.mean(np.sqrt(np.diff(a, axis=ax) ** 2 + eps * eps) - eps) for ax in range(3))

    t = mi.TensorXf(np.ascontiguousarray(x, np.float32))
    dr.enable_grad(t)
    v = losses.total_variation(t, eps=eps)
    dr.backward(v)
    assert v[0] == pytest.approx(tv1(x), rel=1e-5)
    np.testing.assert_allclose(np.array(dr.grad(t)).reshape(x.shape), _fd(tv1, x), rtol=1e-3, atol=1e-6)
    # over all pairs of a full mask: the same value
    full = losses.tv_pairs(np.ones(x.shape[:3], bool))
    assert float(losses.total_variation(mi.TensorXf(np.ascontiguousarray(x, np.float32)), full, eps=eps)[0]) \
        == pytest.approx(tv1(x), rel=1e-5)
    # constant grid: value 0, gradient 0 and finite
    c = mi.TensorXf(np.full((4, 4, 4, 1), 0.5, np.float32))
    dr.enable_grad(c)
    vc = losses.total_variation(c, eps=eps)
    dr.backward(vc)
    assert vc[0] == 0.0 and np.all(np.array(dr.grad(c)) == 0.0)
    # a step of height 1 between x = 3 and 4 against a ramp rising by 1 over the 8 voxels
    xs = np.arange(8, dtype=np.float32)
    step = np.broadcast_to((xs >= 4).astype(np.float32)[None, None, :, None], (4, 4, 8, 1))
    ramp = np.broadcast_to((xs / 7.0)[None, None, :, None], (4, 4, 8, 1))
    cost = {(k, e): float(losses.total_variation(mi.TensorXf(np.ascontiguousarray(g)), eps=e)[0])
            for k, g in (("step", step), ("ramp", ramp)) for e in (1e-3, None)}
    assert cost[("step", 1e-3)] == pytest.approx(cost[("ramp", 1e-3)], rel=0.01)
    assert cost[("step", None)] > 6.0 * cost[("ramp", None)]
    with pytest.raises(ValueError, match="eps"):
        losses.total_variation(t, eps=0.0)


def test_normal_prior_value_and_gradient():
    n = RNG.normal(size=(3, 3, 3, 3))
    ref = RNG.normal(size=(3, 3, 3, 3))
    t = mi.TensorXf(np.ascontiguousarray(n, np.float32))
    dr.enable_grad(t)
    v = losses.normal_prior(t, mi.TensorXf(np.ascontiguousarray(ref, np.float32)))
    dr.backward(v)
    assert v[0] == pytest.approx(np.mean((n - ref) ** 2), rel=1e-5)
    np.testing.assert_allclose(np.array(dr.grad(t)).reshape(n.shape), 2 * (n - ref) / n.size, rtol=1e-4)
    with pytest.raises(ValueError, match="reference"):
        losses.normal_prior(t, mi.TensorXf(np.zeros((2, 3, 3, 3), np.float32)))


def test_normal_consistency_value_and_gradient():
    B = 30
    w = RNG.uniform(0, 1, B)
    n = RNG.normal(size=(B, 3))
    d = RNG.normal(size=(B, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)

    def term(nn):
        c = np.maximum(np.sum(nn * d, 1), 0.0)
        return np.sum(w * c * c)

    nj = mi.Vector3f(*[_f(n[:, k]) for k in range(3)])
    dr.enable_grad(nj)
    v = losses.normal_consistency(_f(w), nj, mi.Vector3f(*[_f(d[:, k]) for k in range(3)]))
    dr.backward(dr.sum(v))
    np.testing.assert_allclose(np.array(v), w * np.maximum(np.sum(n * d, 1), 0) ** 2, rtol=1e-5, atol=1e-7)
    g = np.stack([np.array(dr.grad(nj)[k]) for k in range(3)], -1)
    np.testing.assert_allclose(g, _fd(term, n), rtol=1e-3, atol=1e-6)
    facing = np.sum(n * d, 1) <= 0  # normals facing the camera cost nothing
    assert np.all(np.array(v)[facing] == 0.0) and facing.any()


def _ball_shell(R=32, radius=10.0):
    z, y, x = np.meshgrid(*(np.arange(R) + 0.5,) * 3, indexing="ij")
    sigma = 40.0 * ((x - R / 2) ** 2 + (y - R / 2) ** 2 + (z - R / 2) ** 2 < radius ** 2)
    return sigma, losses.surface_voxels(sigma, 1.0, 20.0)


def test_surface_voxels_lie_on_the_shell_with_outward_normals():
    R, radius = 32, 10.0
    _, sv = _ball_shell(R, radius)
    xyz = sv["ijk"] + 0.5 - R / 2
    r = np.linalg.norm(xyz, axis=1)
    assert len(r) > 1000
    # a shell on the inner side of the surface (where compositing weights lie): no deep interior,
    # no empty space
    assert np.all((r > radius - 2.5) & (r < radius + 1.0))
    assert np.median(r) < radius
    cos = np.sum(sv["normal"] * xyz / r[:, None], axis=1)
    assert np.min(cos) > 0.95  # outward (−∇ occupancy)
    assert abs(sv["weight"].mean() - 1.0) < 1e-5 and np.all(sv["weight"] > 0)
    flat = np.unravel_index(sv["index"], (R, R, R))
    assert np.array_equal(np.stack(flat[::-1], 1), sv["ijk"].astype(int))
    empty = losses.surface_voxels(np.zeros((8, 8, 8)), 1.0, 20.0)
    assert len(empty["index"]) == 0 and empty["normal"].shape == (0, 3)
    with pytest.raises(ValueError, match="sigma_sat"):
        losses.surface_voxels(np.zeros((8, 8, 8)), 1.0, 0.0)


def test_albedo_shading_slope_value_and_gradient():
    R = 32
    _, sv = _ball_shell(R)
    l = np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5])
    c = np.maximum(sv["normal"] @ l, 0.0)
    shade = (3.0 * c / np.pi + 0.25).astype(np.float32)
    w = sv["weight"].astype(np.float64)

    def slope(y):
        s_hat = shade / np.average(shade, weights=w) - 1.0
        return np.average(y / np.average(y, weights=w) * s_hat, weights=w) / np.average(s_hat ** 2, weights=w)

    rng = np.random.default_rng(1)
    cases = {"uniform": np.full(len(c), 0.5), "baked": 0.5 * (1.0 + 0.8 * c),
             "random": rng.uniform(0.2, 0.8, len(c))}
    values = {}
    for name, y in cases.items():
        A = np.full((R, R, R, 3), 0.3, np.float32)
        A.reshape(-1, 3)[sv["index"]] = y[:, None]
        T = mi.TensorXf(A)
        dr.enable_grad(T)
        b = losses.albedo_shading_slope(T, mi.UInt32(sv["index"]), mi.Float(shade), mi.Float(sv["weight"]))
        dr.backward(b)
        values[name] = float(b[0])
        assert values[name] == pytest.approx(slope(y) ** 2, rel=1e-3, abs=1e-6)  # float32 sums
        g = np.array(dr.grad(T)).reshape(-1, 3)
        assert np.all(np.isfinite(g))
        mask = np.ones(R ** 3, bool)
        mask[sv["index"]] = False
        assert np.all(g[mask] == 0.0)  # only the listed voxels
        if name == "baked":  # descending dims the lit side: gradient grows with the shading
            assert np.corrcoef(g[sv["index"], 1], c)[0, 1] > 0.9
            # luminance weights per channel
            gi = g[sv["index"]]
            k = np.argmax(np.abs(gi[:, 1]))
            assert gi[k] / gi[k, 1] == pytest.approx(np.array(losses.LUMA) / losses.LUMA[1], rel=1e-4)
    assert values["uniform"] < 1e-10 and values["random"] < 1e-3 < values["baked"]
    # constant shading, or no light at all: no slope, zero gradient (no division by a zero
    # variance or mean)
    for level in (1.0, 0.0):
        T = mi.TensorXf(np.full((R, R, R, 3), 0.5, np.float32))
        dr.enable_grad(T)
        b = losses.albedo_shading_slope(T, mi.UInt32(sv["index"]), mi.Float(np.full(len(c), level, np.float32)),
                                        mi.Float(sv["weight"]))
        dr.backward(b)
        assert float(b[0]) == 0.0 and np.all(np.array(dr.grad(T)) == 0.0)


def test_colour_groups_memberships():
    # red, yellow, green, cyan, blue, magenta, grey, black, a pale cream
    rgb = np.array([[0.8, 0.1, 0.1], [0.7, 0.7, 0.1], [0.1, 0.8, 0.1], [0.1, 0.7, 0.7], [0.1, 0.1, 0.8],
                    [0.7, 0.1, 0.7], [0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [0.90, 0.86, 0.72]], np.float32)
    a = np.array([np.array(g) for g in losses.colour_groups([mi.Float(rgb[:, k]) for k in range(3)])]).T
    assert a.shape == (9, 1 + len(losses.HUE_CENTRES))
    assert np.allclose(a.sum(1), 1.0, atol=1e-5) and np.all(a >= 0.0)
    assert np.all(np.isfinite(a))
    for i in range(6):  # each saturated primary and secondary mostly in its own hue group
        assert np.argmax(a[i]) == 1 + i and a[i, 1 + i] > 0.7
    assert a[6, 0] > 0.999 and a[7, 0] > 0.999  # grey and black: the grey group
    assert a[8, 0] > 0.3  # a pale colour is partly grey
    # white light scales all channels alike: the memberships do not change
    b = np.array([np.array(g) for g in losses.colour_groups([mi.Float(0.3 * rgb[:, k]) for k in range(3)])]).T
    assert np.allclose(a[:7], b[:7], atol=1e-5)


def test_albedo_shading_slope_by_colour_ignores_parts_lit_unequally():
    """A red part in the light, a blue part in the shade, each of one albedo: one slope over
    both sees the red part's brighter albedo as following the light, the slope within colours
    sees none.  Within one colour an albedo that follows the light is caught either way."""
    rng = np.random.default_rng(3)
    n = 4000
    part = np.arange(n) < n // 2  # True: red, lit
    shade = np.where(part, rng.uniform(0.8, 1.2, n), rng.uniform(0.2, 0.4, n)).astype(np.float32)
    R = 20
    idx = rng.choice(R ** 3, n, replace=False).astype(np.uint32)
    w = mi.Float(np.ones(n, np.float32))

    def slope(rgb, by_colour):
        A = np.full((R, R, R, 3), 0.3, np.float32)
        A.reshape(-1, 3)[idx] = rgb
        T = mi.TensorXf(A)
        dr.enable_grad(T)
        b = losses.albedo_shading_slope(T, mi.UInt32(idx), mi.Float(shade), w, by_colour=by_colour)
        dr.backward(b)
        assert np.all(np.isfinite(np.array(dr.grad(T))))
        return float(b[0])

    red, blue = np.array([0.8, 0.15, 0.1], np.float32), np.array([0.1, 0.15, 0.4], np.float32)
    parts = np.where(part[:, None], red, blue)
    assert slope(parts, False) > 0.2  # β ≈ 0.5
    assert slope(parts, True) < 1e-5
    # within each part the albedo rises with the light: both see it
    baked = parts * (0.7 + 0.3 * shade / np.where(part, 1.0, 0.3))[:, None]
    assert slope(baked, True) > 0.01
    # one colour: the grouped slope is the global one
    one = red[None, :] * (0.6 + 0.4 * shade)[:, None]
    assert slope(one, True) == pytest.approx(slope(one, False), rel=1e-3)
