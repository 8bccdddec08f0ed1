"""The object box from the masks' visual hull, thin structures in the hull, and a sheet fit."""
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data import sphere_cameras
from npr_mi.data.bbox import (MaskViews, aspect_box, cube_box, carve_votes, estimate_bbox, fit_bbox, mask_outside_box,
                              pad_bbox, parse_bbox, select_bbox)
from npr_mi.data.groundtruth import render_gt
from npr_mi.fit.hull import hull_density, hull_mask, visual_hull


def _sphere_masks(cams, centre, radius, ss=2):
    """Analytic coverage of a sphere (ss² rays per pixel)."""
    out = []
    for cam in cams:
        o, d = cam.with_resolution(cam.width * ss).rays()
        oc = o - centre
        b = np.sum(oc * d, -1)
        disc = b * b - (np.sum(oc * oc, -1) - radius * radius)
        hit = (disc > 0) & (-b + np.sqrt(np.maximum(disc, 0)) > 0)
        out.append(hit.reshape(cam.height, ss, cam.width, ss).mean((1, 3)))
    return np.array(out, np.float32)


def _mitsuba_masks(scene, cams, ss=3):
    """Pixel coverage of a Mitsuba scene (ss² ray casts per pixel)."""
    return np.array([render_gt(scene, c.with_resolution(c.width * ss))["mask"]
                     .reshape(c.height, ss, c.width, ss).mean((1, 3)) for c in cams], np.float32)


SHEET = {"type": "scene", "s": {"type": "rectangle",
                                "to_world": mi.ScalarTransform4f().scale([0.8, 0.6, 1.0])}}
ROD_P0, ROD_P1 = np.array([-0.9, -0.3, 0.1]), np.array([0.9, 0.4, -0.1])


@pytest.mark.parametrize("scale,offset", [(1.4, (0, 0, 0)), (10.0, (30, -5, 12)),
                                          (0.05, (0.3, -0.2, 0.25))])
def test_estimate_bbox_at_any_scale_and_offset(scale, offset):
    c = np.array(offset, float)
    cams = sphere_cameras(24, 4.5 * scale, np.radians(40), 48, seed=2, target=c)
    lo, hi = estimate_bbox(cams, _sphere_masks(cams, c, scale), margin=0.0)
    true_lo, true_hi = c - scale, c + scale
    diam = 2 * scale
    # the visual hull holds the object and is tight to a few per cent of its size
    assert np.all(lo <= true_lo + 0.01 * diam) and np.all(hi >= true_hi - 0.01 * diam)
    assert np.abs(np.r_[lo - true_lo, hi - true_hi]).max() < 0.05 * diam
    # the margin is a fraction of the size, not a world length
    lo2, hi2 = estimate_bbox(cams, _sphere_masks(cams, c, scale), margin=0.1)
    np.testing.assert_allclose(lo - lo2, 0.1 * (hi - lo).max(), rtol=1e-6)


def test_flat_sheet_gets_a_box_with_a_minimum_thickness():
    cams = sphere_cameras(16, 4.0, np.radians(40), 48, seed=1)
    scene = mi.load_dict(SHEET)
    lo, hi = estimate_bbox(cams, _mitsuba_masks(scene, cams), margin=0.0, min_thickness_voxels=3,
                           resolution=128)
    assert np.all(lo[:2] <= [-0.79, -0.59]) and np.all(hi[:2] >= [0.79, 0.59])
    assert np.all(lo[:2] >= [-0.9, -0.7]) and np.all(hi[:2] <= [0.9, 0.7])
    assert lo[2] < 0 < hi[2] and hi[2] - lo[2] < 0.7
    # a zero-thickness box (a sheet's meta bbox) is widened to 3 voxels of a 128³ grid
    plo, phi = pad_bbox([-0.8, -0.6, 0.0], [0.8, 0.6, 0.0], margin=0.0, min_thickness_voxels=3,
                        resolution=128)
    assert phi[2] - plo[2] == pytest.approx(3 * 1.6 / 128)
    np.testing.assert_allclose([plo[:2], phi[:2]], [[-0.8, -0.6], [0.8, 0.6]])
    with pytest.raises(ValueError, match="bbox"):
        pad_bbox([0, 0, 0], [0, 0, 0])


def _cell_of(points, lo, hi, res):
    idx = np.clip(((points - lo) / (hi - lo) * res).astype(int), 0, res - 1)
    return idx[:, 2], idx[:, 1], idx[:, 0]


@pytest.mark.parametrize("shape", ["sheet", "rod"])
def test_thin_structures_survive_hull_init_and_carving(shape):
    rng = np.random.default_rng(0)
    if shape == "sheet":  # zero thickness, lying on a voxel boundary
        scene = mi.load_dict(SHEET)
        u = rng.uniform(-1, 1, (4000, 2))
        pts = np.c_[0.8 * u[:, 0], 0.6 * u[:, 1], np.zeros(len(u))]
    else:  # 0.05 wide: under one voxel of the 32³ grid, about one pixel
        scene = mi.load_dict({"type": "scene", "s": {"type": "cylinder", "radius": 0.025,
                                                     "p0": ROD_P0.tolist(), "p1": ROD_P1.tolist()}})
        pts = ROD_P0 + rng.uniform(0, 1, (4000, 1)) * (ROD_P1 - ROD_P0)
    cams = sphere_cameras(24, 4.0, np.radians(40), 64, seed=1)
    masks = _mitsuba_masks(scene, cams)
    lo, hi, R = np.full(3, -1.06), np.full(3, 1.06), 32
    hull = visual_hull(cams, masks, lo, hi, R, 0.5)  # as the fit's initial σ
    cell = _cell_of(pts, lo, hi, R)
    # the voxels holding the object start with density, but for a few where the sheet is
    # thinner than half a pixel in grazing views (before: the whole sheet was carved away)
    need = 0.97 if shape == "sheet" else 1.0
    assert np.mean(hull[cell] > 0) >= need
    assert np.mean(hull_density(hull, 40.0)[cell] > 1.0) >= need
    # the fit's carving (a 64³ hull resampled to each stage, dilated by 2 voxels) keeps it all
    carve64 = visual_hull(cams, masks, lo, hi, 64, 0.5, supersample=1)
    for res in (24, 32, 48):
        keep = hull_mask(carve64, res, dilate=2)
        assert np.all(keep[_cell_of(pts, lo, hi, res)]), res
        assert keep.mean() < 0.3, res  # and carves the rest of the box
    # and the hull stays thin: far from the object, nothing is kept
    far = np.linalg.norm(np.stack(np.meshgrid(*[(np.arange(R) + 0.5) / R * 2.12 - 1.06] * 3,
                                              indexing="ij"), -1), axis=-1) > 1.2
    assert hull[far].max() == 0.0


def test_carve_votes_tolerance_and_empty_views():
    cams = sphere_cameras(8, 4.0, np.radians(40), 32, seed=3)
    masks = _sphere_masks(cams, np.zeros(3), 0.5)
    pts = np.array([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0], [3.0, 3.0, 3.0]])
    np.testing.assert_array_equal(carve_votes(cams, masks, pts), [True, False, False])
    # a view whose mask is wrongly empty is ignored; a view with a wrong blob is outvoted
    bad = masks.copy()
    bad[0] = 0.0
    np.testing.assert_array_equal(carve_votes(cams, bad, pts), [True, False, False])
    bad[1] = 0.0
    bad[1, :2, :2] = 1.0
    assert not carve_votes(cams, bad, pts)[0]
    assert carve_votes(cams, bad, pts, tolerance=1)[0]
    with pytest.raises(ValueError, match="tolerance"):
        carve_votes(cams, masks, pts, tolerance=-1)
    with pytest.raises(ValueError, match="masks"):
        carve_votes(cams, masks[:3], pts)
    with pytest.raises(ValueError, match="empty"):
        estimate_bbox(cams, np.zeros_like(masks))


def test_prepared_mask_views_carve_as_the_masks_and_keep_a_hull_once():
    """:class:`MaskViews` gives the votes of the raw masks (framed carving on or off); one made
    with another threshold is refused; a visual hull from it is kept, so the same hull (a 16³
    grid supersampled twice and a 32³ one share their carving) is not carved again."""
    cams = sphere_cameras(8, 4.0, np.radians(40), 32, seed=3)
    masks = _sphere_masks(cams, np.array([0.1, 0.0, -0.1]), 0.5)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.0, 1.0, (500, 3))
    views = MaskViews(cams, masks, 0.5)
    for kw in ({}, {"radius": 0.05}, {"framed_carving": False}, {"tolerance": 1, "pixel_margin": 0.0}):
        ref = carve_votes(cams, masks, pts, **kw)
        assert 0 < ref.sum() < len(pts)
        np.testing.assert_array_equal(carve_votes(cams, views, pts, **kw), ref)
    with pytest.raises(ValueError, match="threshold"):
        carve_votes(cams, views, pts, threshold=0.3)
    with pytest.raises(ValueError, match="views"):
        carve_votes(cams[:4], views, pts)
    h16 = visual_hull(cams, views, [-1] * 3, [1] * 3, 16, 0.5, supersample=2)
    np.testing.assert_array_equal(h16, visual_hull(cams, masks, [-1] * 3, [1] * 3, 16, 0.5, supersample=2))
    assert len(views.memo) == 2  # the centre and the footprint carvings of the 32³ lattice
    h32 = visual_hull(cams, views, [-1] * 3, [1] * 3, 32, 0.5, supersample=1)
    assert len(views.memo) == 2  # carved once
    np.testing.assert_array_equal(h32, visual_hull(cams, masks, [-1] * 3, [1] * 3, 32, 0.5, supersample=1))
    assert 0.05 < h32.mean() < 0.5


def test_select_bbox_override_hint_and_report(monkeypatch, capsys):
    r = 1.4  # a NeRF-synthetic-sized object whose meta box claims [-1, 1]³
    cams = sphere_cameras(16, 6.0, np.radians(40), 48, seed=4)
    masks = _sphere_masks(cams, np.zeros(3), r)
    lo, hi, src, warn = select_bbox(cams, masks, hint=[[-1] * 3, [1] * 3])
    assert src == "masks" and "crops" in warn
    assert np.all(lo < -r) and np.all(hi > r) and np.all(hi < 1.1 * r + 0.1)
    assert mask_outside_box(cams, masks, [-1] * 3, [1] * 3) > 0.05
    assert mask_outside_box(cams, masks, [-r] * 3, [r] * 3) == 0.0
    # a right hint is used as it is (no margin); a far too large one is not
    lo, hi, src, warn = select_bbox(cams, masks, hint=[[-r] * 3, [r] * 3])
    assert src == "meta.json" and warn is None
    np.testing.assert_allclose([lo, hi], [[-r] * 3, [r] * 3])
    assert select_bbox(cams, masks, hint=[[-5] * 3, [5] * 3])[2] == "masks"
    lo, hi, src, _ = select_bbox(cams, masks, override=parse_bbox("-2,-2,-2,2,3,2"))
    assert src == "--bbox"
    np.testing.assert_allclose([lo, hi], [[-2, -2, -2], [2, 3, 2]])
    # the fit's box: a cube around the hull (a sphere's aspect box too), one line on stderr
    monkeypatch.setenv("NPR_MI_QUIET", "0")
    for aspect in (False, True):
        lo, hi = fit_bbox(cams, masks, aspect=aspect)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("fit: box [") and "(from masks)" in err[0]
        assert np.ptp(hi - lo) == pytest.approx(0.0, abs=1e-9) and np.all(hi > r)
    for bad in ("1,2,3", "0,0,0,1,1,0", "a,b,c,d,e,f", "0,0,0,1,1,nan"):
        with pytest.raises(ValueError):
            parse_bbox(bad)


def test_fit_cli_rejects_a_bad_bbox(tmp_path, capsys):
    from npr_mi.cli import main

    (tmp_path / "transforms_train.json").write_text("{}")
    with pytest.raises(SystemExit) as e:
        main(["fit", str(tmp_path), str(tmp_path / "f.npz"), "--bbox", "0,0,0,1,1,0"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bbox" in err[0] and "max > min" in err[0]


def _lit_scene(shape_xml: str) -> str:
    """A Mitsuba scene of one shape under a sun and a constant ambient."""
    return f"""<scene version="3.0.0">
  {shape_xml}
  <emitter type="directional"><vector name="direction" value="-0.4, -0.8, -0.45"/>
    <rgb name="irradiance" value="3, 3, 3"/></emitter>
  <emitter type="constant"><rgb name="radiance" value="0.3, 0.3, 0.3"/></emitter>
</scene>
"""


def _test_iou(model, test) -> float:
    """Mask IoU of a fitted model's opacity over a dataset's test views."""
    from npr_mi.field.shading_model import render_rgb

    inter = union = 0
    for cam, g in zip(test.cameras, test.gt):
        _, a = render_rgb(model, cam)
        m, p = g["mask"] > 0.5, a > 0.5
        inter, union = inter + (m & p).sum(), union + (m | p).sum()
    assert union > 100
    return inter / union


SHEET_XML = _lit_scene("""<shape type="rectangle"><transform name="to_world"><scale value="0.9, 0.7, 1"/>
    <rotate x="1" angle="-20"/><rotate y="1" angle="15"/></transform>
    <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf></bsdf>
  </shape>""")


def test_flat_sheet_fits(tmp_path):
    """A flat object (zero-thickness meta bbox) fits: before, refused or fitted to nothing."""
    from npr_mi.data import DatasetConfig, load_dataset, make_dataset
    from npr_mi.fit import fit_data, fit_field
    from npr_mi.fit.config import preset

    (tmp_path / "sheet.xml").write_text(SHEET_XML)
    ds = make_dataset(tmp_path / "sheet.xml", tmp_path / "ds",
                      DatasetConfig(views=12, test_views=3, res=64, spp=4), lines=False)
    data = fit_data(ds)
    ext = data.bbox_max - data.bbox_min  # a box of the (tilted) sheet's aspect around it
    assert ext[0] > 1.8 and ext[1] > 1.3 and ext[2] < 0.6 * ext[0]
    cfg = preset("fast", resolutions=(32,), iterations=(120,), batch_rays=2048, light_grid_res=32,
                 shadow_refresh=50, refine_iterations=0)
    res = fit_field(data, cfg)
    assert res.field.sigma.shape[2] == 32 and res.field.sigma.shape[0] < 20
    assert _test_iou(res.model, load_dataset(ds, "test")) > 0.9


def test_plain_nerf_dataset_gets_a_box_around_its_object(tmp_path):
    """Only transforms_train.json + RGBA PNGs (no meta.json): the box comes from the masks."""
    import json

    import imageio.v3 as iio

    from npr_mi.fit import fit_data

    r = 1.4  # the size of the real NeRF-synthetic objects: cropped by a [-1.06, 1.06]³ box
    cams = sphere_cameras(12, 6.0, np.radians(40), 40, seed=5)
    alpha = _sphere_masks(cams, np.zeros(3), r)
    (tmp_path / "train").mkdir()
    frames = []
    for i, (c, a) in enumerate(zip(cams, alpha)):
        rgba = np.concatenate([np.full(a.shape + (3,), 0.6), a[..., None]], -1)
        iio.imwrite(tmp_path / "train" / f"r_{i}.png", np.round(rgba * 255).astype(np.uint8))
        frames.append({"file_path": f"./train/r_{i}", "transform_matrix": c.c2w.tolist()})
    (tmp_path / "transforms_train.json").write_text(
        json.dumps({"camera_angle_x": float(np.radians(40)), "frames": frames}))
    d = fit_data(tmp_path)
    assert np.all(d.bbox_min < -r) and np.all(d.bbox_max > r)
    assert np.all(d.bbox_max - d.bbox_min < 2 * r * 1.3)  # 12 views: a loose hull, plus margins


def test_density_scale_of_a_box():
    from npr_mi.fit.config import preset
    from npr_mi.fit.hull import REFERENCE_SIDE, density_scale, scale_density_params

    assert density_scale([-1.06] * 3, [1.06] * 3) == 1.0
    assert density_scale([0, 0, 0], [REFERENCE_SIDE / 2, 0.1, 0.1]) == pytest.approx(2.0)
    cfg = preset("fast")
    assert scale_density_params(cfg, 1.0) is cfg
    c2 = scale_density_params(cfg, 2.0)
    assert (c2.sigma_init, c2.lr_sigma, c2.normal_sigma_sat) == pytest.approx(
        (2 * cfg.sigma_init, 2 * cfg.lr_sigma, 2 * cfg.normal_sigma_sat))
    assert c2.weights.tv_sigma == pytest.approx(cfg.weights.tv_sigma / 4)
    with pytest.raises(ValueError, match="bbox"):
        density_scale([0, 0, 0], [0, 0, 0])


def test_aspect_box_whole_cells_and_grid_shape():
    """The aspect box holds the object with its margin in whole cells of side / cells; every stage
    of 32·k voxels along its largest side then has cubic voxels, and a cube gives R³."""
    from npr_mi.field.grid import Field, grid_shape

    lo0, hi0 = np.array([0.3, -0.2, 0.25]) - [1.0, 0.4, 0.05], np.array([0.3, -0.2, 0.25]) + [1.0, 0.4, 0.05]
    lo, hi = aspect_box(lo0, hi0, margin=0.06, cells=32)
    side = 2.0 * 1.06
    np.testing.assert_allclose(0.5 * (lo + hi), [0.3, -0.2, 0.25], atol=1e-12)
    np.testing.assert_allclose((hi - lo)[0], side)  # the largest side: padded, 32 cells exactly
    assert np.all(lo <= lo0 - 0.03 * 2.0 + 1e-12) and np.all(hi >= hi0 + 0.03 * 2.0 - 1e-12)
    n = (hi - lo) / (side / 32)
    np.testing.assert_allclose(n, np.round(n), atol=1e-9)
    assert np.all((hi - lo) - (hi0 - lo0 + 0.06 * 2.0) < side / 32 + 1e-12)  # rounded up by < 1 cell
    for R in (32, 64, 128, 256):
        shape = grid_shape(lo, hi, R)
        assert shape[2] == R and shape == tuple(int(round(k)) * R // 32 for k in n[::-1])
        vs = Field(lo, hi, np.zeros(shape, np.float32)).voxel_size
        np.testing.assert_allclose(vs, vs[0], rtol=1e-9)
    assert grid_shape([-1] * 3, [1] * 3, 48) == (48, 48, 48)
    assert grid_shape([0, 0, 0], [1, 1, 1e-4], 64) == (2, 64, 64)  # never fewer than 2 voxels
    with pytest.raises(ValueError, match="bbox"):
        grid_shape([0, 0, 0], [1, 0, 1], 32)
    with pytest.raises(ValueError, match="res"):
        grid_shape([0, 0, 0], [1, 1, 1], 0)
    with pytest.raises(ValueError, match="bbox"):
        aspect_box([0, 0, 0], [1, 1, 0])
    clo, chi = cube_box(lo0, hi0, margin=0.06)  # the cube of the baseline presets: same centre
    np.testing.assert_allclose(chi - clo, [side] * 3)
    np.testing.assert_allclose(0.5 * (clo + chi), [0.3, -0.2, 0.25], atol=1e-12)
    with pytest.raises(ValueError, match="bbox"):
        cube_box([0, 0, 0], [1, np.nan, 1])


#: An elongated bar (1.6 × 0.4 × 0.4, turned 8° about y): a cube around it is mostly empty.
BAR_XML = _lit_scene("""<shape type="cube"><transform name="to_world"><scale value="0.8, 0.2, 0.2"/>
    <rotate y="1" angle="8"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>
  </shape>""")


def test_elongated_object_fits_a_grid_of_its_aspect(tmp_path):
    """An elongated bar: the aspect box's grids have cubic voxels, a seventh of a cube's, the
    shadow grids follow them, and the fit is as good as in a cube."""
    from npr_mi.data import DatasetConfig, load_dataset, make_dataset
    from npr_mi.fit import fit_data, fit_field
    from npr_mi.fit.config import preset

    (tmp_path / "bar.xml").write_text(BAR_XML)
    ds = make_dataset(tmp_path / "bar.xml", tmp_path / "ds",
                      DatasetConfig(views=12, test_views=3, res=48, spp=4), lines=False)
    test = load_dataset(ds, "test")
    cfg = preset("fast", resolutions=(16, 32), iterations=(60, 60), batch_rays=2048, light_grid_res=32,
                 shadow_refresh=50, refine_iterations=0)
    out = {}
    for box in ("aspect", "cube"):
        data = fit_data(ds, box=box, cells=16)
        res = fit_field(data, cfg.replace(box=box))
        f = res.field
        res.model.refresh_shadows(cfg.light_grid_res)
        shadows = {tuple(t.tensor().shape[:3]) for t in res.model.shadow.values()}
        out[box] = (f.sigma.shape, _test_iou(res.model, test), f.voxel_size, res.stats, shadows)
    shape, iou, vs, stats, shadows = out["aspect"]
    assert shape[2] == 32 and shape[0] < 20 and shape[1] < 20  # X along the bar, Y and Z short
    assert np.prod(shape) < 0.2 * 32 ** 3
    assert shadows == {shape}  # the sun's transmittance grid has the field's voxels
    np.testing.assert_allclose(vs, vs[0], rtol=1e-6)  # cubic voxels
    assert stats[-1]["grid"] == [shape[2], shape[1], shape[0]]
    assert out["cube"][0] == (32, 32, 32)
    assert iou > 0.9 and iou > out["cube"][1] - 0.02
