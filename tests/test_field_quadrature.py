"""One quadrature: the fit's forward march and the AOV march of the same field agree to 1e-5."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.field.grid import Field, ray_box, ray_box_np
from npr_mi.field.march import march
from npr_mi.field.quadrature import absorb, segments
from npr_mi.field.shading_model import ShadingModel, render_rgb
from npr_mi.data import Camera, look_at

BG = (0.2, 0.5, 0.9)


def _field(res=20):
    c = (np.arange(res) + 0.5) / res * 2 - 1
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    sigma = 25.0 / (1 + np.exp((r - 0.6) / 0.06))
    rng = np.random.default_rng(0)
    albedo = rng.uniform(0.1, 0.9, (res, res, res, 3))
    return Field([-1] * 3, [1] * 3, sigma.astype(np.float32), albedo=albedo.astype(np.float32))


def _rays(n=256, seed=1):
    rng = np.random.default_rng(seed)
    o = rng.normal(size=(n, 3))
    o = 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.8, 0.8, (n, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = lambda a: mi.Float(np.ascontiguousarray(a, np.float32))  # noqa: E731
    return (mi.Point3f(*[f(o[:, k]) for k in range(3)]), mi.Vector3f(*[f(d[:, k]) for k in range(3)]),
            f(rng.random(n)), o, d)


def _model(field):
    # a constant light of radiance 1 and no other: every sample's colour is its albedo
    return ShadingModel(field, [{"type": "constant", "radiance": [1.0] * 3}], background=BG)


@pytest.mark.parametrize("jittered", [False, True])
def test_fit_forward_equals_the_aov_march(jittered):
    field = _field()
    model = _model(field)
    integ = mi.load_dict({"type": "field_fit", "step_scale": 0.75})
    integ.model = model
    o, d, jit, _, _ = _rays()
    off = jit if jittered else mi.Float(0.5)
    with dr.suspend_grad():
        L, A = integ.march(dr.ADMode.Primal, o, d, off if jittered else dr.full(mi.Float, 0.5, dr.width(o)))
    raw = march(field, o, d, ("albedo", "opacity"), step=integ.step_size(), offset=off, skip_empty=False)
    A_np, w_np = np.array(A), np.array(raw["weight"])
    assert w_np.max() > 0.99 and (w_np < 1e-3).any()  # rays through the solid and past it
    np.testing.assert_allclose(A_np, w_np, atol=1e-5)
    ref = np.array(raw["albedo"]) + (1.0 - w_np) * np.array(BG)[:, None]
    np.testing.assert_allclose(np.array(L), ref, atol=1e-5)


def test_render_rgb_equals_composited_aovs():
    """Per pixel: the RGB renderer of a field = albedo·opacity + (1 − opacity)·background of its AOVs."""
    from npr_mi.field.march import render_aovs

    field = _field()
    cam = Camera(look_at(np.array([0.4, 0.9, 3.0]), np.zeros(3)), 24, 24, np.radians(40))
    rgb, alpha = render_rgb(_model(field), cam)
    aov = render_aovs(field, cam, aovs=("albedo", "opacity"), step=0.75 * 2.0 / 20, skip_empty=False)
    np.testing.assert_allclose(alpha, aov["opacity"], atol=2e-5)
    ref = aov["albedo"] * aov["opacity"][..., None] + (1 - aov["opacity"][..., None]) * np.array(BG)
    np.testing.assert_allclose(rgb, ref, atol=2e-5)


def test_segments_tile_the_chord_and_absorb_composites():
    t0, t1 = mi.Float(0.5, 1.0, 2.0), mi.Float(2.0, 1.0, 2.05)
    n, delta = segments(t0, t1, mi.Bool(True, True, True), 0.4)
    np.testing.assert_allclose(np.array(n), [4, 0, 1])  # ceil(1.5/0.4), empty chord, a step larger than it
    np.testing.assert_allclose(np.array(n * delta), [1.5, 0.0, 0.05], rtol=1e-6)
    w, tr = absorb(mi.Float(0.5), mi.Float(2.0), mi.Float(0.25))
    assert tr[0] == pytest.approx(np.exp(-0.5), rel=1e-6) and w[0] == pytest.approx(0.5 * (1 - np.exp(-0.5)), rel=1e-6)


def test_a_chord_of_whole_steps_keeps_its_count_under_rounding():
    """A chord of exactly m steps gets m segments whether rounding makes it a little longer or
    shorter (at a one-voxel step an axis-aligned ray through the box is such a chord; the same
    scene moved or scaled otherwise fitted with another quadrature); a chord a hundredth of a
    step longer gets m + 1."""
    step = 2.0 / 32  # one voxel of a 32³ grid over [-1, 1]
    m = np.array([1.0, 7.0, 32.0, 55.0])
    for rel in (-3e-7, 0.0, 3e-7):  # float32 rounding of box entry and exit points
        n, delta = segments(mi.Float(0.0), mi.Float(m * step * (1 + rel)), mi.Bool(True), step)
        np.testing.assert_array_equal(np.asarray(n), m)
        np.testing.assert_allclose(np.asarray(delta), step, rtol=1e-6)
    n, _ = segments(mi.Float(0.0), mi.Float((m + 0.01) * step), mi.Bool(True), step)
    np.testing.assert_array_equal(np.asarray(n), m + 1)


def test_ray_box_helpers_agree():
    _, _, _, o, d = _rays(500, seed=4)
    d[:5, 0] = 0.0  # axis-parallel directions
    d[:5] /= np.linalg.norm(d[:5], axis=1, keepdims=True)
    lo, hi = np.array([-0.7, -0.4, -0.9]), np.array([0.6, 0.8, 0.3])
    t0, t1, hit = ray_box_np(lo, hi, o, d)
    f = lambda a: mi.Float(np.ascontiguousarray(a, np.float32))  # noqa: E731
    j0, j1, jh = ray_box(lo, hi, mi.Point3f(*[f(o[:, k]) for k in range(3)]),
                         mi.Vector3f(*[f(d[:, k]) for k in range(3)]))
    assert 50 < hit.sum() < 450
    np.testing.assert_array_equal(np.array(jh), hit)
    np.testing.assert_allclose(np.array(j0)[hit], t0[hit], atol=1e-4)
    np.testing.assert_allclose(np.array(j1)[hit], t1[hit], atol=1e-4)
    # independent check: the entry and exit points lie on the box surface, the midpoint inside
    for t in (t0, t1):
        p = o[hit] + t[hit, None] * d[hit]
        on_face = np.min(np.minimum(np.abs(p - lo), np.abs(p - hi)), axis=1)
        assert on_face.max() < 1e-9
    mid = o[hit] + 0.5 * (t0 + t1)[hit, None] * d[hit]
    assert np.all((mid > lo) & (mid < hi))


def test_samples_past_the_entry_are_shaded_with_the_entry_normal():
    """With the normal grid and ``normal_opacity``: every sample past the ray's entry into the surface
    takes the normal read there, so a shell whose grid turns inside it shades as its entry faces."""
    from helpers import normal_where_opacity_reaches, soft_slab

    field, z, sig, nrm = soft_slab()
    field.albedo = np.full(field.sigma.shape + (3,), 0.5, np.float32)
    l = np.array([np.sin(np.radians(60.0)), 0.0, np.cos(np.radians(60.0))])  # toward the light
    E = 3.0
    cam = Camera(look_at(np.array([0.0, 0.0, 4.0]), np.zeros(3)), 5, 5, np.radians(2.0))

    def centre(q):
        model = ShadingModel(field, [{"type": "directional", "direction": (-l).tolist(), "irradiance": [E] * 3}],
                             background=BG)  # no shadow grid: the light reaches every sample
        model.use_normal_grid, model.normal_opacity = True, q
        rgb, alpha = render_rgb(model, cam)
        return rgb[2, 2], alpha[2, 2]

    n_q = normal_where_opacity_reaches(0.15, z, sig, nrm)
    rgb, alpha = centre(0.15)
    assert alpha > 0.99
    want = 0.5 * E * max(n_q @ l, 0.0) / np.pi * alpha + (1 - alpha) * np.array(BG)
    # (the normal is the crossing sample's, up to one step past the exact crossing, and the samples
    # before it keep their own: 4 % here, where the grid turns 70° over half the box)
    np.testing.assert_allclose(rgb, want, rtol=0.05)
    mean, _ = centre(0.0)  # each sample its own normal: the inside turns toward the light
    assert np.all(mean > 1.2 * want)


def test_a_fitted_field_renders_with_the_normal_opacity_of_its_fit():
    """``ShadingModel.from_field`` shades as the fit did: its ``normal_opacity`` (0 for fields saved
    before the setting, whose fits shaded every sample with its own normal)."""
    from helpers import soft_slab

    field, *_ = soft_slab()
    field.albedo = np.full(field.sigma.shape + (3,), 0.5, np.float32)
    lights = [{"type": "constant", "radiance": [1.0] * 3}]
    field.meta = {"shaded_with_normal_grid": True, "lights": lights, "fit_config": {"normal_opacity": 0.15}}
    model = ShadingModel.from_field(field)
    assert model.use_normal_grid and model.normal_opacity == 0.15
    field.meta = {"shaded_with_normal_grid": True, "lights": lights, "fit_config": {}}
    assert ShadingModel.from_field(field).normal_opacity == 0.0
    # a fit that learns its normal grid shades each sample with its own normal
    field.meta["fit_config"] = {"normal_opacity": 0.15, "lr_normal": 0.03}
    assert ShadingModel.from_field(field).normal_opacity == 0.0
