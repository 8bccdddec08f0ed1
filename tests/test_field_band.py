"""The sparse surface band: lookups, gradients through its atlas, copies, storage, the fit's band stage."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.field.band import BRICK, Band, brick_grid_shape, consolidate, fine_shape
from npr_mi.field.grid import Field
from npr_mi.field.io import load_field, save_field

LO, HI = [-1.0, -0.5, 0.0], [1.0, 1.0, 2.0]


def _points(n, seed=0):
    rng = np.random.default_rng(seed)
    P = rng.uniform(LO, HI, (n, 3))
    return P, mi.Point3f(*(mi.Float(P[:, i].astype(np.float32)) for i in range(3)))


@pytest.fixture(scope="module")
def grids():
    rng = np.random.default_rng(1)
    fine = rng.uniform(0, 10, (33, 40, 24)).astype(np.float32)
    keep = rng.uniform(size=brick_grid_shape(fine.shape)) < 0.6
    coarse = rng.uniform(0, 10, (5, 6, 7)).astype(np.float32)
    return fine, keep, coarse


def test_band_adds_its_residual_in_its_bricks_and_replaces_albedo(grids):
    """σ in a brick is the dense σ plus the band lattice's residual; albedo comes from the band;
    elsewhere the dense grids answer; the gradient of σ comes from the same texels."""
    fine, keep, coarse = grids
    band = Band.from_dense(keep, {"sigma": fine, "albedo": np.stack([fine / 10] * 3, -1)})
    assert band.count == keep.sum() and 0.3 < band.fraction < 0.9
    f = Field(LO, HI, coarse, albedo=np.full(coarse.shape + (3,), 0.25, np.float32), band=band)
    ref, dense = Field(LO, HI, fine), Field(LO, HI, coarse)
    P, p = _points(20000)
    in_band = np.array(band.locate(f.to_local(p), f.band_index())[0])
    assert 0.3 < in_band.mean() < 0.9
    a, b, c = (np.array(x.eval_sigma(p)) for x in (f, ref, dense))
    assert np.abs(a - (b + c))[in_band].max() < 1e-4 * fine.max()
    assert np.array_equal(a[~in_band], c[~in_band])
    alb = np.array(f.eval_albedo(p))
    assert np.abs(alb[0][in_band] - np.clip(b[in_band] / 10, 0, 1)).max() < 1e-4
    assert np.allclose(alb[:, ~in_band], 0.25)
    # the gradient adds up the same way (interior: the clamped border is flat on both)
    ga, gb, gc = (np.array(x.eval_sigma_grad(p)[1]) for x in (f, ref, dense))
    assert np.abs(ga - (gb + gc))[:, in_band].max() < 1e-4 * np.abs(gb).max()
    assert np.array_equal(ga[:, ~in_band], gc[:, ~in_band])
    # a negative residual takes σ to 0, never below
    neg = Field(LO, HI, coarse, band=Band.from_dense(keep, {"sigma": -2.0 * fine - 20.0}))
    v = np.array(neg.eval_sigma(p))
    assert np.all(v[in_band] == 0.0) and np.array_equal(v[~in_band], c[~in_band])


def test_to_dense_round_trip_and_an_empty_band_is_the_dense_field(grids):
    fine, keep, coarse = grids
    band = Band.from_dense(keep, {"sigma": fine})
    back = band.to_dense("sigma", np.full_like(fine, -1.0))
    covered = back >= 0
    assert np.array_equal(back[covered], fine[covered]) and 0.3 < covered.mean() < 1.0
    empty = Band.from_dense(np.zeros_like(keep), {"sigma": fine})
    _, p = _points(4000, seed=3)
    a = np.array(Field(LO, HI, coarse, band=empty).eval_sigma(p))
    assert np.array_equal(a, np.array(Field(LO, HI, coarse).eval_sigma(p)))


def test_bands_of_one_layout_share_their_texel_maps_and_no_one_writes_them(grids):
    """A second Band with the same index (the fit rebuilds one per use) reuses the first one's
    texel maps, which are read-only; another layout gets its own, and round-trips the same."""
    fine, keep, _ = grids
    a = Band.from_dense(keep, {"sigma": fine})
    b = Band(a.index.copy(), a.shape, dict(a.grids), a.brick)
    assert b.owner() is a.owner() and b.lattice_index() is a.lattice_index()
    with pytest.raises(ValueError):
        b.owner()[0] = 5
    other = keep.copy()
    other.flat[np.flatnonzero(keep)[0]] = False
    c = Band.from_dense(other, {"sigma": fine})
    assert c.owner() is not a.owner() and not np.array_equal(c.lattice_index(), a.lattice_index())
    back = c.to_dense("sigma", np.full_like(fine, -1.0))
    assert np.array_equal(back[back >= 0], fine[back >= 0])


def test_copies_share_one_gradient_equal_to_the_dense_lattices(grids):
    """The gradient of a loss through the atlas, summed onto each texel's owner, is the gradient
    with respect to the dense fine lattice at that point; fixed texels get none."""
    fine, keep, coarse = grids
    band = Band.from_dense(keep, {"sigma": fine})
    f = Field(LO, HI, coarse, band=band)
    t = mi.TensorXf(band.grids["sigma"])
    dr.enable_grad(t)
    f.bind("band_sigma", t, sanitized=True)
    _, p = _points(20000, seed=4)
    w = mi.Float(np.linspace(0.5, 2.0, 20000).astype(np.float32))
    dr.backward(dr.sum(w * f.eval_sigma(p)))
    owner = band.owner()
    fixed = owner < 0
    g = np.array(consolidate(dr.grad(t).array, mi.Int32(np.where(fixed, 0, owner).astype(np.int32)),
                             mi.Bool(fixed)))
    ref = Field(LO, HI, fine)
    td = mi.TensorXf(fine[..., None])
    dr.enable_grad(td)
    ref.bind("sigma", td, sanitized=True)
    in_band = band.locate(ref.to_local(p), f.band_index())[0]
    dr.backward(dr.sum(dr.select(in_band, w, 0.0) * ref.eval_sigma(p)))
    gd = np.array(dr.grad(td).array)
    lattice = band._texel_maps()[0]
    own = band.owned()
    # every owned texel carries the dense gradient of its lattice point, and so do its copies
    assert np.allclose(g[own], gd[lattice[own]], rtol=1e-3, atol=1e-3 * np.abs(gd).max())
    assert np.array_equal(g[~fixed], g[owner[~fixed]])
    assert np.all(g[fixed] == 0) and fixed.any() and np.abs(g).max() > 0


def test_band_survives_save_load_and_copy(tmp_path, grids):
    fine, keep, coarse = grids
    band = Band.from_dense(keep, {"sigma": fine, "normal": np.zeros(fine.shape + (3,), np.float32)})
    f = Field(LO, HI, coarse, band=band)
    g = load_field(save_field(f, tmp_path / "b.npz"))
    h = f.copy()
    for x in (g, h):
        assert x.band is not band and np.array_equal(x.band.index, band.index)
        assert set(x.band.grids) == {"sigma", "normal"}
        assert np.array_equal(x.band.grids["sigma"], band.grids["sigma"])
    np.testing.assert_allclose(g.lattice_voxel_size, (np.array(HI) - LO) / [24, 40, 33])
    assert np.allclose(Field(LO, HI, coarse).lattice_voxel_size, Field(LO, HI, coarse).voxel_size)


def test_band_lookups_stay_finite_on_hostile_texels(grids):
    fine, keep, coarse = grids
    bad = fine.copy()
    bad[::3] = np.nan
    bad[1::3] = np.inf
    bad[2::5] = -1e30
    f = Field(LO, HI, coarse, band=Band.from_dense(keep, {"sigma": bad}))
    _, p = _points(5000, seed=5)
    v, g = f.eval_sigma_grad(p)
    assert np.all(np.isfinite(np.array(v))) and np.all(np.array(v) >= 0)
    assert np.all(np.isfinite(np.array(g)))
    assert np.all(np.isfinite(np.array(f.eval_sigma_cubic_grad(p))))


def test_a_gap_the_dense_grid_cannot_hold_stays_empty_in_the_band():
    """Two slabs 1.5 fine voxels apart: the 2× finer band reads σ = 0 on the gap's mid-plane,
    the dense grid of the same box cannot (its trilinear ramps meet there)."""
    R, f = 16, 2
    N = R * f
    fine = np.zeros((N, N, N), np.float32)
    fine[:, :, 10:15] = 50.0  # slab A: fine voxels 10..14
    fine[:, :, 17:22] = 50.0  # slab B: 17..21 — between them, the voxels 15, 16
    coarse = fine.reshape(R, f, R, f, R, f).mean(axis=(1, 3, 5))
    keep = np.ones(brick_grid_shape(fine.shape), bool)
    dense = Field([0, 0, 0], [1, 1, 1], coarse)
    band = Band(np.arange(keep.size, dtype=np.int32).reshape(keep.shape), fine.shape)
    u, _ = band.texel_coords()  # σ's residual: the fine lattice minus the dense σ there
    at = np.array(dense._sigma_fetch(mi.Point3f(*(mi.Float(u[:, i].astype(np.float32)) for i in range(3))),
                                     mi.Bool(True), with_grad=False)[0])
    band.set_dense("sigma", fine)
    band.grids["sigma"] = band.grids["sigma"] - at.reshape(band.grids["sigma"].shape)
    band_field = Field([0, 0, 0], [1, 1, 1], coarse, band=band)
    x = 16.0 / N  # the mid-plane of the gap
    ys = np.linspace(0.1, 0.9, 50).astype(np.float32)
    p = mi.Point3f(mi.Float(np.full(50, x, np.float32)), mi.Float(ys), mi.Float(ys[::-1].copy()))
    assert np.array(band_field.eval_sigma(p)).max() < 1e-3
    assert np.array(dense.eval_sigma(p)).min() > 10.0
    inside = mi.Point3f(mi.Float(np.full(50, 12.5 / N, np.float32)), mi.Float(ys), mi.Float(ys))
    assert np.allclose(np.array(band_field.eval_sigma(inside)), 50.0, atol=1e-3)


def test_band_shapes_and_bad_arguments():
    assert fine_shape((5, 6, 7), 2) == (10, 12, 14)
    assert brick_grid_shape((257, 17, 9), BRICK) == (32, 2, 1)
    with pytest.raises(ValueError, match="factor"):
        fine_shape((4, 4, 4), 0)
    with pytest.raises(ValueError, match="band index"):
        Band(np.zeros((3, 3, 3), np.int32), (16, 16, 16))
    with pytest.raises(ValueError, match="band sigma"):
        Band(np.zeros((2, 2, 2), np.int32) - 1, (16, 16, 16), {"sigma": np.zeros((3, 3, 3, 1))})
    with pytest.raises(ValueError, match="band:"):
        Field(LO, HI, np.zeros((4, 4, 4)), band="not a band")
    f = Field(LO, HI, np.zeros((4, 4, 4)))
    with pytest.raises(ValueError, match="no band"):
        f.bind("band_sigma", mi.TensorXf(np.zeros((9, 9, 9, 1), np.float32)))


# ------------------------------------------------------------------ the fit's band stage ---
@pytest.fixture(scope="module")
def sphere_data():
    from helpers import sphere_fit_data

    return sphere_fit_data(0.6)[0]


def _band_cfg(**kw):
    from npr_mi.fit.config import preset

    base = dict(resolutions=(8, 16), iterations=(6, 6), batch_rays=256, shadow_refresh=2, light_grid_res=8,
                band_factor=2, band_iterations=4, refine_iterations=2, band_albedo=True,
                normal_filter_passes=8)  # the default's crease-preserving normals
    base.update(kw)
    return preset("fast", **base)


def test_band_stage_starts_from_the_last_grid_stage(sphere_data):
    """σ's residual starts at 0: the band stage starts from exactly the last grid stage's field."""
    from npr_mi.fit.hull import world_config
    from npr_mi.fit.loop import fit_field
    from npr_mi.fit.params import band_base, band_of, init_band, stage_field

    cfg = _band_cfg()
    res = fit_field(sphere_data, cfg, stop_after_stage=1)
    params = {k: v for k, v in res.params.items() if k != "normal"}
    params.update(init_band(params, sphere_data, world_config(cfg, sphere_data.bbox_min, sphere_data.bbox_max)))
    band = band_of(params)
    assert band.count > 0 and band.shape == (32, 32, 32)
    with_band = stage_field(sphere_data, params)
    without = stage_field(sphere_data, {k: v for k, v in params.items() if not k.startswith("band_")})
    rng = np.random.default_rng(0)
    P = rng.uniform(sphere_data.bbox_min, sphere_data.bbox_max, (20000, 3)).astype(np.float32)
    p = mi.Point3f(*(mi.Float(P[:, i]) for i in range(3)))
    a, b = np.array(with_band.eval_sigma(p)), np.array(without.eval_sigma(p))
    inb = np.array(band.locate(with_band.to_local(p), with_band.band_index())[0])
    assert inb.mean() > 0.1 and b[inb].max() > 1.0
    assert np.abs(a - b).max() <= 1e-5 * b.max()
    # the base of the residual is the dense σ at the lattice points
    u, valid = band.texel_coords()
    pu = mi.Point3f(*(mi.Float(u[valid][:, i].astype(np.float32)) for i in range(3)))
    ref = np.array(without._sigma_fetch(pu, mi.Bool(True), with_grad=False)[0])
    assert np.abs(band_base(params, sphere_data)[valid] - ref).max() <= 1e-5 * ref.max()
    sig = params["sigma"][..., 0]
    # the sphere's surface (σ rising through half its maximum) lies inside the band's bricks
    surf = np.argwhere((sig > 0.3 * sig.max()) & (sig < 0.7 * sig.max()))
    assert len(surf) > 0
    u = (surf[:, ::-1] + 0.5) / sig.shape[0]
    pu = mi.Point3f(*(mi.Float(u[:, i].astype(np.float32)) for i in range(3)))
    assert np.array(band.locate(pu, with_band.band_index())[0]).all()


def test_the_band_stages_march_only_where_sigma_can_be_non_zero(sphere_data):
    """The band and refinement stages march the cells of :func:`~npr_mi.fit.loop.band_support`
    (with the dense σ's): on a fitted band σ is exactly 0 outside them, and they leave out cells
    the bricks overlap (the bricks reach beyond the hull carve the residual lives in); with σ
    fixed, the cells around the positive residual, fewer still."""
    from npr_mi.field.occupancy import sample_support
    from npr_mi.fit.hull import hull_mask, visual_hull
    from npr_mi.fit.loop import band_support, fit_field
    from npr_mi.fit.params import band_of, stage_shape

    cfg = _band_cfg(refine_iterations=0)
    res = fit_field(sphere_data, cfg, seed=0)
    band, dense = band_of(res.params), res.params["sigma"][..., 0]
    hull = visual_hull(sphere_data.cameras, sphere_data.mask_views(cfg.hull_threshold), sphere_data.bbox_min,
                       sphere_data.bbox_max, stage_shape(sphere_data, max(64, cfg.resolutions[0])),
                       cfg.hull_threshold, supersample=1)
    f = band.shape[0] // dense.shape[0]
    cells = band_support(band, hull_mask(hull, band.shape, dilate=2 * f), dense.shape)
    support = sample_support(dense > 0) | cells
    bricks = sample_support(dense > 0) | sample_support(band.cell_mask(dense.shape))
    assert not (support & ~bricks).any() and (bricks & ~support).sum() > 0.05 * bricks.sum()
    rng = np.random.default_rng(1)
    P = rng.uniform(sphere_data.bbox_min, sphere_data.bbox_max, (200000, 3)).astype(np.float32)
    sigma = np.array(res.field.eval_sigma(mi.Point3f(*(mi.Float(P[:, i]) for i in range(3)))))
    lo, hi = np.asarray(sphere_data.bbox_min), np.asarray(sphere_data.bbox_max)
    ijk = np.clip(((P - lo) / (hi - lo) * np.array(dense.shape[::-1])).astype(int), 0, np.array(dense.shape[::-1]) - 1)
    inside = support[ijk[:, 2], ijk[:, 1], ijk[:, 0]]
    assert (sigma[inside] > 0).mean() > 0.05  # the check sees density where it may be
    assert np.all(sigma[~inside] == 0.0)
    in_bricks_only = bricks[ijk[:, 2], ijk[:, 1], ijk[:, 0]] & ~inside
    assert in_bricks_only.sum() > 1000  # ... and points the bricks alone would have marched
    # σ fixed (the refinement): around the dense σ and the positive residual only
    fixed = sample_support(dense > 0) | band_support(band, band.to_dense("sigma", np.zeros(band.shape)) > 0,
                                                     dense.shape)
    assert not (fixed & ~support).any() and (support & ~fixed).any()
    assert np.all(sigma[~fixed[ijk[:, 2], ijk[:, 1], ijk[:, 0]]] == 0.0)


def test_a_fit_with_a_band_is_finite_saved_and_resumes_bit_identically(sphere_data, tmp_path):
    from npr_mi.fit.loop import fit_field
    from npr_mi.metrics.image import mask_iou  # noqa: F401  (the metric the fit is scored with)

    n = dr.thread_count()
    dr.set_thread_count(1)
    try:
        cfg = _band_cfg()
        a = fit_field(sphere_data, cfg, seed=3)
        ck = tmp_path / "f.ckpt.npz"
        fit_field(sphere_data, cfg, seed=3, checkpoint=ck, stop_after_stage=2)  # after the band stage
        r = fit_field(sphere_data, cfg, seed=3, checkpoint=ck, resume=True)
    finally:
        dr.set_thread_count(n)
    assert [s["kind"] for s in a.stats] == ["grid", "grid", "band", "refine"]
    assert {"band_index", "band_sigma", "band_albedo", "band_normal"} <= set(a.params)
    for k in a.params:
        assert np.array_equal(a.params[k], r.params[k]), k
        assert np.all(np.isfinite(a.params[k])), k
    f = a.field
    assert f.band is not None and set(f.band.grids) == {"sigma", "albedo", "normal"}
    assert f.meta["band"]["bricks"] == f.band.count > 0
    assert f.meta["normal_source"] == "filtered"
    # the band changed σ (it was fitted), and the copies of a texel stayed equal
    s = f.band.grids["sigma"].ravel()
    owner = f.band.owner()
    fixed = owner < 0
    assert np.array_equal(s[~fixed], s[owner[~fixed]])
    g = load_field(save_field(f, tmp_path / "band.npz"))
    assert np.array_equal(g.band.grids["sigma"], f.band.grids["sigma"])
    # the fitted field renders the sphere: its opacity covers the masks (0.91 measured, 0.93
    # without the band at this tiny size)
    from npr_mi.field.march import render_aovs

    ious = []
    for cam, img in zip(sphere_data.cameras, sphere_data.images):
        op = render_aovs(g, cam, aovs=("opacity",))["opacity"] > 0.5
        mask = img[..., 3] > 0.5
        ious.append((op & mask).sum() / (op | mask).sum())
    assert np.mean(ious) > 0.85


def _band_only_sphere(radius=0.3, centre=(0.1, -0.05, 0.0)):
    """A field whose dense grid is empty and whose band holds a sphere on a 2× finer lattice."""
    R = 16
    N = 2 * R
    ax = (np.arange(N) + 0.5) / N * 2 - 1
    zz, yy, xx = np.meshgrid(ax, ax, ax, indexing="ij")
    r = np.sqrt((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 + (zz - centre[2]) ** 2)
    fine = (60.0 * np.clip((radius - r) / (2.0 / N) + 0.5, 0, 1)).astype(np.float32)
    band = Band.from_dense(np.ones(brick_grid_shape(fine.shape), bool), {"sigma": fine})
    return Field([-1, -1, -1], [1, 1, 1], np.zeros((R, R, R), np.float32), band=band), fine


def test_export_scan_bounds_and_renders_read_the_band():
    """Density only the band holds is seen by every consumer: the lattice σ, mesh export (at the
    band's resolution), the scan's occupied box and the AOV renderer."""
    from npr_mi.data.cameras import sphere_cameras
    from npr_mi.edges.scan import occupied_box
    from npr_mi.field.export import field_mesh
    from npr_mi.field.march import render_aovs

    f, fine = _band_only_sphere()
    assert np.array_equal(f.lattice_sigma(), fine)
    verts, faces, _, level = field_mesh(f, level=30.0)
    r = np.linalg.norm(verts - np.array([0.1, -0.05, 0.0]), axis=1)
    assert len(faces) > 500 and abs(np.median(r) - 0.3) < 0.02 and r.std() < 0.02
    lo, hi = occupied_box(f, 1.0)
    assert np.all(lo < [-0.2, -0.35, -0.3]) and np.all(hi > [0.4, 0.25, 0.3]) and np.all(hi - lo < 0.9)
    cam = sphere_cameras(1, 3.0, np.radians(40), 32, seed=0)[0]
    op = render_aovs(f, cam, aovs=("opacity",))["opacity"]
    empty = render_aovs(Field([-1, -1, -1], [1, 1, 1], np.zeros((16, 16, 16), np.float32)), cam,
                        aovs=("opacity",))["opacity"]
    assert op.max() > 0.99 and 0.02 < (op > 0.5).mean() < 0.3 and empty.max() == 0.0


def test_float32_smoothed_normals_match_float64():
    """The band's lattice gets its normals in float32 (half the memory): the same normals."""
    from npr_mi.field.normals import smoothed_normals

    _, fine = _band_only_sphere()
    a = smoothed_normals(fine, 1.5, 20.0)
    b = smoothed_normals(fine, 1.5, 20.0, dtype=np.float32)
    has = np.linalg.norm(a, axis=-1) > 0.5
    assert has.mean() > 0.05
    cos = np.clip(np.sum(a * b, -1)[has], -1, 1)
    assert np.degrees(np.arccos(cos)).max() < 0.05


def _two_slabs_data(gap_voxels: float, lattice: int = 32, res: int = 64):
    """Two diffuse slabs a gap of ``gap_voxels`` fine voxels (of a ``lattice``³ grid over [-1, 1]³)
    apart, seen by 8 views in the gap's plane (which see through it) and 10 views around."""
    from npr_mi.data.cameras import Camera, look_at
    from npr_mi.fit import FitData

    from helpers import SPHERE_LIGHTS

    g, w = gap_voxels * 2.0 / lattice, 0.4

    def slab(cx):
        return {"type": "cube", "to_world": mi.ScalarTransform4f().translate([cx, 0, 0]).scale([w / 2, 0.5, 0.5]),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}}

    scene = mi.load_dict({
        "type": "scene", "a": slab(-(g + w) / 2), "b": slab((g + w) / 2),
        "sun": {"type": "directional", "direction": SPHERE_LIGHTS[0]["direction"],
                "irradiance": {"type": "rgb", "value": SPHERE_LIGHTS[0]["irradiance"]}},
        "amb": {"type": "constant", "radiance": {"type": "rgb", "value": SPHERE_LIGHTS[1]["radiance"]}},
        "integrator": {"type": "path", "max_depth": 2, "hide_emitters": True}})
    rng = np.random.default_rng(0)
    dirs = [[0.0, 0.6 * np.sin(a), np.cos(a)] for a in 2 * np.pi * (np.arange(8) + 0.5) / 8]
    dirs += list(rng.normal(size=(10, 3)))
    cams, imgs = [], []
    for v in dirs:
        v = np.asarray(v, float) / np.linalg.norm(v)
        cam = Camera(look_at(4.0 * v), res, res, np.radians(35))
        img = np.array(mi.render(scene, sensor=cam.sensor(spp=16)), np.float32)
        a = img[..., 3:4]
        cams.append(cam)
        imgs.append(np.concatenate([np.where(a > 1e-4, img[..., :3] / np.maximum(a, 1e-4), 0.0), a], -1))
    return FitData(cams, np.stack(imgs), SPHERE_LIGHTS, [-1, -1, -1], [1, 1, 1], diffuse_only=True), g, w


def test_the_band_opens_a_gap_the_dense_grid_fills():
    """Two slabs 3 fine voxels apart (1.5 voxels of the 16³ grid): the dense fit leaves density in
    the gap, the band stage empties it (measured: median σ on the gap's mid-plane 0.29 of the
    slabs' with the dense grid, 0.03 with the band at ``lr_band`` 0.5 after 100 steps; the default
    0.125 takes 100 steps to 0.18).  The L1 albedo prior beside σ (``fast``'s 0.3) slows it: 0.35
    after 100 band steps, 0.02 after 300."""
    import dataclasses

    from npr_mi.fit import fit_field
    from npr_mi.fit.config import preset

    data, g, w = _two_slabs_data(3.0)
    ys = np.linspace(-0.4, 0.4, 21).astype(np.float32)
    yy, zz = (a.ravel() for a in np.meshgrid(ys, ys))
    mid = mi.Point3f(mi.Float(np.zeros_like(yy)), mi.Float(yy), mi.Float(zz))
    inside = mi.Point3f(mi.Float(np.full_like(yy, (g + w) / 2)), mi.Float(yy), mi.Float(zz))
    ratio = {}
    for bf, l1, steps in ((0, 0.0, 100), (2, 0.0, 100), (2, 0.3, 300)):
        cfg = preset("fast", resolutions=(8, 16), iterations=(60, 60), batch_rays=2048, band_factor=bf,
                     band_iterations=steps, refine_iterations=0, shadow_refresh=20, light_grid_res=16,
                     lr_band=0.5)
        cfg = cfg.replace(weights=dataclasses.replace(cfg.weights, tv_albedo_l1_sigma=l1))
        f = fit_field(data, cfg, seed=0).field
        ratio[bf, l1] = float(np.median(np.array(f.eval_sigma(mid))) / np.median(np.array(f.eval_sigma(inside))))
    assert ratio[0, 0.0] > 0.15, ratio
    assert ratio[2, 0.0] < 0.05, ratio
    assert ratio[2, 0.3] < 0.05, ratio


def test_without_band_albedo_the_dense_albedo_goes_on_being_fitted(sphere_data):
    from npr_mi.fit.loop import fit_field

    cfg = _band_cfg(band_albedo=False, refine_iterations=0)
    n = dr.thread_count()
    dr.set_thread_count(1)  # the two fits replay the grid stages bit for bit
    try:
        before = fit_field(sphere_data, cfg, seed=1, stop_after_stage=1)
        after = fit_field(sphere_data, cfg, seed=1)
    finally:
        dr.set_thread_count(n)
    assert "band_albedo" not in after.params and "band_sigma" in after.params
    assert set(after.field.band.grids) == {"sigma", "normal"}
    assert not np.array_equal(before.params["albedo"], after.params["albedo"])
    # the dense σ stayed as the last grid stage left it: the band refines it
    assert np.array_equal(before.params["sigma"], after.params["sigma"])
