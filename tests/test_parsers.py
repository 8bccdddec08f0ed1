"""Dataset readers on foreign datasets built from scratch (json + imageio, never make_dataset).

The reference is an analytic sphere drawn with an OpenCV-convention pinhole
model written here (x right, y down, z forward; K = [[fx, 0, cx], [0, fy, cy]]):
a loaded camera must cast rays that hit the sphere exactly where it was drawn,
and project points where this independent model puts them.
"""
import json
import math
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from npr_mi.data import Camera, DatasetError, load_dataset, look_at
from npr_mi.data.parsers import detect_layout, parse_color

CENTRE = np.array([0.3, -0.2, 0.25])
RADIUS = 1.4
_GL_TO_CV = np.diag([1.0, -1.0, -1.0])


def draw_sphere(c2w, w, h, fx, fy, cx, cy, centre=CENTRE, radius=RADIUS):
    """Hit mask, world normal and distance of the sphere at every pixel centre (OpenCV model)."""
    R = np.asarray(c2w)[:3, :3] @ _GL_TO_CV
    o = np.asarray(c2w)[:3, 3]
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1) @ R.T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return _hit(o, d, centre, radius)


def _hit(o, d, centre=CENTRE, radius=RADIUS):
    oc = o - centre
    b = np.sum(d * oc, -1)
    disc = b * b - (np.sum(oc * oc, -1) - radius * radius)
    t = -b - np.sqrt(np.maximum(disc, 0))
    hit = (disc > 0) & (t > 0)
    n = (o + t[..., None] * d - centre) / radius
    return hit, n, t


def project_cv(c2w, X, fx, fy, cx, cy):
    """Pixel (x, y) of world point X with the OpenCV model."""
    R = np.asarray(c2w)[:3, :3] @ _GL_TO_CV
    p = R.T @ (np.asarray(X) - np.asarray(c2w)[:3, 3])
    return np.array([fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy])


def poses(n, dist=5.0, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        out.append(look_at(CENTRE + dist * d, CENTRE + rng.normal(size=3) * 0.1))
    return out


def sphere_pixels(hit, n, rgb=True, alpha=True):
    """8-bit image of the sphere: colour from the normal, background white."""
    col = np.where(hit[..., None], 0.15 + 0.35 * (n + 1.0), 1.0)
    img = np.round(np.clip(col, 0, 1) * 255).astype(np.uint8)
    if alpha:
        img = np.concatenate([img, (hit * 255).astype(np.uint8)[..., None]], -1)
    return img


def write_nerf(root, split="train", n=3, w=40, h=30, fov=0.9, ext=False, alpha=True, folder=None, seed=0):
    root = Path(root)
    folder = folder or split
    (root / folder).mkdir(parents=True, exist_ok=True)
    fx = 0.5 * w / math.tan(0.5 * fov)
    frames, hits = [], []
    for i, c2w in enumerate(poses(n, seed=seed)):
        hit, nrm, _ = draw_sphere(c2w, w, h, fx, fx, w / 2, h / 2)
        iio.imwrite(root / folder / f"r_{i}.png", sphere_pixels(hit, nrm, alpha=alpha))
        frames.append({"file_path": f"./{folder}/r_{i}" + (".png" if ext else ""), "rotation": 0.0125,
                       "transform_matrix": c2w.tolist()})
        hits.append(hit)
    (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": fov, "frames": frames}))
    return np.array(hits), fx


def _rays_hit(cam):
    o, d = cam.rays()
    return _hit(o, d)[0]


def _one_line(e):
    assert "\n" not in str(e.value)
    return str(e.value)


# ------------------------------------------------------------ NeRF-synthetic ---
@pytest.mark.parametrize("ext", [False, True])
def test_nerf_synthetic_poses_intrinsics_and_masks(tmp_path, ext):
    hits, fx = write_nerf(tmp_path, "train", ext=ext)
    write_nerf(tmp_path, "val", n=2, seed=1)
    assert detect_layout(tmp_path) == "nerf-synthetic"
    for split, n in (("train", 3), ("val", 2)):
        ds = load_dataset(tmp_path, split)
        assert len(ds) == n and ds.images.shape == (n, 30, 40, 4)
        assert ds.meta["layout"] == "nerf-synthetic" and ds.meta["mask_source"] == "alpha"
    ds = load_dataset(tmp_path, "train")
    np.testing.assert_array_equal(ds.masks > 0.5, hits)
    for cam, hit, c2w in zip(ds.cameras, hits, poses(3)):
        assert cam.focal == pytest.approx(fx) and cam.fy == pytest.approx(fx)
        assert np.mean(_rays_hit(cam) != hit) < 2e-3
        X = CENTRE + np.array([0.2, 0.5, -0.3])
        np.testing.assert_allclose(cam.project(X[None])[0][0], project_cv(c2w, X, fx, fx, 20, 15), atol=1e-6)
    # colour is sRGB-decoded to linear
    raw = iio.imread(tmp_path / "train/r_0.png")[..., :3] / 255.0
    lin = np.where(raw <= 0.04045, raw / 12.92, ((raw + 0.055) / 1.055) ** 2.4)
    np.testing.assert_allclose(ds.rgb[0], lin, atol=1e-5)


@pytest.mark.parametrize("centre,radius,dist", [((0.0, 0.0, 0.0), 0.5, 2.5), ((30.0, -12.0, 7.5), 6.0, 25.0),
                                                 ((0.3, -0.2, 0.25), 0.05, 0.3)])
def test_any_scale_and_offset_in_the_scene_units(tmp_path, centre, radius, dist):
    """Objects of any size anywhere: the loaded cameras see the sphere where it was drawn."""
    centre = np.asarray(centre)
    rng = np.random.default_rng(7)
    frames, hits, fov, w = [], [], 0.7, 36
    fx = 0.5 * w / math.tan(0.5 * fov)
    (tmp_path / "train").mkdir()
    for i in range(3):
        d = rng.normal(size=3)
        c2w = look_at(centre + dist * d / np.linalg.norm(d), centre)
        hit, nrm, _ = draw_sphere(c2w, w, w, fx, fx, w / 2, w / 2, centre, radius)
        iio.imwrite(tmp_path / "train" / f"r_{i}.png", sphere_pixels(hit, nrm))
        frames.append({"file_path": f"./train/r_{i}", "transform_matrix": c2w.tolist()})
        hits.append(hit)
    (tmp_path / "transforms_train.json").write_text(json.dumps({"camera_angle_x": fov, "frames": frames}))
    ds = load_dataset(tmp_path)
    for cam, hit in zip(ds.cameras, hits):
        assert hit.sum() > 20
        o, d = cam.rays()
        assert np.mean(_hit(o, d, centre, radius)[0] != hit) < 3e-3
        np.testing.assert_allclose(cam.project(centre[None])[0][0], [w / 2, w / 2], atol=1e-6)


def test_nerf_synthetic_800_pixel_val_split_as_in_the_real_datasets(tmp_path):
    write_nerf(tmp_path, "val", n=1, w=800, h=800, fov=0.6911112070083618)
    ds = load_dataset(tmp_path, "val")
    assert ds.images.shape == (1, 800, 800, 4)
    assert ds.cameras[0].focal == pytest.approx(1111.1110311937682)
    assert np.mean(_rays_hit(ds.cameras[0]) != (ds.masks[0] > 0.5)) < 1e-4


def test_missing_split_lists_the_splits_there(tmp_path):
    write_nerf(tmp_path, "train")
    with pytest.raises(DatasetError, match=r"transforms_test.json: no such file \(splits here: train\)") as e:
        load_dataset(tmp_path, "test")
    _one_line(e)
    with pytest.raises(ValueError, match="split"):
        load_dataset(tmp_path, "../train")


# ----------------------------------------------------------------- nerfstudio ---
def write_nerfstudio(root, n=6, w=48, h=36, fx=52.0, fy=47.0, cx=21.3, cy=19.6, per_frame=False,
                     masks=False, jpeg=False, extra=None):
    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    frames, hits = [], []
    for i, c2w in enumerate(poses(n, seed=3)):
        k = (fx + i, fy - i, cx + 0.5 * i, cy - 0.25 * i) if per_frame else (fx, fy, cx, cy)
        hit, nrm, _ = draw_sphere(c2w, w, h, *k)
        name = f"images/frame_{i:05d}." + ("jpg" if jpeg else "png")
        iio.imwrite(root / name, sphere_pixels(hit, nrm, alpha=not (masks or jpeg)))
        fr = {"file_path": name, "transform_matrix": c2w.tolist()}
        if per_frame:
            fr.update(fl_x=k[0], fl_y=k[1], cx=k[2], cy=k[3], w=w, h=h)
        if masks:
            (root / "masks").mkdir(exist_ok=True)
            iio.imwrite(root / f"masks/mask_{i:05d}.png", (hit * 255).astype(np.uint8))
            fr["mask_path"] = f"masks/mask_{i:05d}.png"
        frames.append(fr)
        hits.append((hit, k, c2w))
    tf = {"camera_model": "OPENCV", "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": frames}
    if not per_frame:
        tf.update(fl_x=fx, fl_y=fy, cx=cx, cy=cy, w=w, h=h)
    tf.update(extra or {})
    (root / "transforms.json").write_text(json.dumps(tf))
    return hits


@pytest.mark.parametrize("per_frame", [False, True])
def test_nerfstudio_anisotropic_offcentre_intrinsics(tmp_path, per_frame):
    ref = write_nerfstudio(tmp_path, per_frame=per_frame)
    assert detect_layout(tmp_path) == "nerfstudio"
    ds = load_dataset(tmp_path, "all")
    assert ds.meta["layout"] == "nerfstudio" and len(ds) == 6
    for cam, (hit, k, c2w) in zip(ds.cameras, ref):
        fx, fy, cx, cy = k
        np.testing.assert_allclose([cam.focal, cam.fy, cam.cx, cam.cy], k)
        np.testing.assert_allclose(cam.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        assert np.mean(_rays_hit(cam) != hit) < 2e-3
        X = CENTRE + np.array([-0.4, 0.3, 0.6])
        np.testing.assert_allclose(cam.project(X[None])[0][0], project_cv(c2w, X, *k), atol=1e-6)
    np.testing.assert_array_equal(ds.masks > 0.5, [r[0] for r in ref])


def test_nerfstudio_march_rays_follow_the_intrinsics(tmp_path):
    from npr_mi.field.march import camera_rays

    ref = write_nerfstudio(tmp_path, n=1)
    cam = load_dataset(tmp_path, "all").cameras[0]
    _, d, _ = camera_rays(cam)
    d = np.array(d).reshape(3, cam.height, cam.width).transpose(1, 2, 0)
    _, d_ref = cam.rays()
    np.testing.assert_allclose(d, d_ref, atol=2e-6)
    o = np.broadcast_to(cam.origin, d.shape)
    assert np.mean(_hit(o, d)[0] != ref[0][0]) < 2e-3


def test_nerfstudio_mitsuba_sensor_of_an_offcentre_camera(tmp_path):
    import mitsuba as mi

    write_nerfstudio(tmp_path, n=1, fx=50.0, fy=50.0)
    cam = load_dataset(tmp_path, "all").cameras[0]
    s = cam.sensor()
    for px in [(3.5, 4.5), (30.25, 20.75), (47.5, 35.5)]:
        ray, _ = s.sample_ray(0.0, 0.5, mi.Point2f(px[0] / cam.width, px[1] / cam.height), mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(np.array(ray.d).ravel(), cam.pixel_directions(np.array(px)), atol=1e-5)
    with pytest.raises(ValueError, match="square pixels"):
        Camera(cam.c2w, 48, 36, cam.fov_x, fy=40.0).sensor_dict()


def test_nerfstudio_mask_path_and_jpeg(tmp_path):
    ref = write_nerfstudio(tmp_path, masks=True, jpeg=True)
    ds = load_dataset(tmp_path, "all")
    assert ds.meta["mask_source"] == "mask_path"
    np.testing.assert_array_equal(ds.masks > 0.5, [r[0] for r in ref])


def test_nerfstudio_splits_by_filenames_or_deterministically(tmp_path):
    write_nerfstudio(tmp_path, n=10)
    tr, te = load_dataset(tmp_path, "train"), load_dataset(tmp_path, "test")
    assert len(tr) == 9 and len(te) == 1 and set(tr.file_paths).isdisjoint(te.file_paths)
    assert tr.file_paths[0].endswith("00000.png") and tr.file_paths[-1].endswith("00009.png")
    assert load_dataset(tmp_path, "val").file_paths == te.file_paths
    names = [f"images/frame_{i:05d}.png" for i in range(10)]
    write_nerfstudio(tmp_path, n=10, extra={"train_filenames": names[:7], "val_filenames": names[7:9],
                                            "test_filenames": ["./" + names[9]]})
    assert load_dataset(tmp_path, "train").file_paths == names[:7]
    assert load_dataset(tmp_path, "val").file_paths == names[7:9]
    assert load_dataset(tmp_path, "test").file_paths == names[9:]
    write_nerfstudio(tmp_path, n=10, extra={"train_filenames": ["images/nope.png"]})
    with pytest.raises(DatasetError, match="train_filenames names 'images/nope.png'") as e:
        load_dataset(tmp_path, "train")
    _one_line(e)
    with pytest.raises(DatasetError, match="no split 'bogus'"):
        load_dataset(tmp_path, "bogus")


def test_nerfstudio_applied_transform_is_kept(tmp_path):
    at = [[1.0, 0, 0, 0.5], [0, 0, 1, 0], [0, -1, 0, 2.0]]
    write_nerfstudio(tmp_path, n=2, extra={"applied_transform": at, "applied_scale": 0.25})
    ds = load_dataset(tmp_path, "all")
    np.testing.assert_allclose(ds.meta["applied_transform"], at + [[0, 0, 0, 1]])
    assert ds.meta["applied_scale"] == 0.25
    np.testing.assert_allclose(ds.cameras[0].c2w, poses(2, seed=3)[0])   # poses used as written


@pytest.mark.parametrize("extra,match", [
    ({"k1": 0.05}, r"lens distortion \(k1=0.05\) is not supported"),
    ({"p2": -0.001, "k3": 0.2}, r"lens distortion \(k3=0.2, p2=-0.001\)"),
    ({"camera_model": "OPENCV_FISHEYE"}, "camera_model 'OPENCV_FISHEYE' is not supported"),
    ({"fl_x": -3.0}, r"fl_x must be a number in \(0, inf\), got -3.0"),
    ({"w": 47}, r"frame_00000.png: image is 48x36, expected 47x36"),
])
def test_nerfstudio_unsupported_cameras_are_refused(tmp_path, extra, match):
    write_nerfstudio(tmp_path, n=2, extra=extra)
    with pytest.raises(DatasetError, match=match) as e:
        load_dataset(tmp_path, "all")
    assert "transforms.json" in _one_line(e) or "frame_00000.png" in str(e.value)


# ------------------------------------------------------------------- TensoIR ---
def write_tensoir(root, split="train", n=3, res=32, fov=0.8, albedo=(0.6, 0.3, 0.1), gt=True):
    root = Path(root)
    fx = 0.5 * res / math.tan(0.5 * fov)
    ref = []
    for i, c2w in enumerate(poses(n, seed=5)):
        d = root / f"{split}_{i:03d}"
        d.mkdir(parents=True)
        hit, nrm, _ = draw_sphere(c2w, res, res, fx, fx, res / 2, res / 2)
        iio.imwrite(d / "rgba.png", sphere_pixels(hit, nrm))
        a8 = (hit * 255).astype(np.uint8)[..., None]
        if gt:
            alb = np.where(hit[..., None], np.round(np.array(albedo) * 255), 0).astype(np.uint8)
            iio.imwrite(d / "albedo.png", np.concatenate([alb, a8], -1))
            enc = np.where(hit[..., None], np.round((nrm + 1) / 2 * 255), 0).astype(np.uint8)
            iio.imwrite(d / "normal.png", np.concatenate([enc, a8], -1))
        (d / "metadata.json").write_text(json.dumps({
            "imh": res, "imw": res, "cam_angle_x": fov,
            "cam_transform_mat": ",".join(repr(float(x)) for x in c2w.ravel())}))
        ref.append((hit, nrm, c2w))
    return ref, fx


def test_tensoir_views_poses_and_ground_truth(tmp_path):
    ref, fx = write_tensoir(tmp_path, "train", n=3)
    write_tensoir(tmp_path, "test", n=2)
    assert detect_layout(tmp_path) == "tensoir"
    ds = load_dataset(tmp_path, "train")
    assert ds.meta["layout"] == "tensoir" and len(ds) == 3
    assert ds.file_paths == ["train_000/rgba.png", "train_001/rgba.png", "train_002/rgba.png"]
    assert len(load_dataset(tmp_path, "test")) == 2
    for cam, g, (hit, nrm, c2w) in zip(ds.cameras, ds.gt, ref):
        np.testing.assert_allclose(cam.c2w, c2w, atol=1e-12)
        assert cam.focal == pytest.approx(fx)
        assert np.mean(_rays_hit(cam) != hit) < 2e-3
        np.testing.assert_array_equal(g["mask"] > 0.5, hit)
        np.testing.assert_allclose(g["albedo"][hit], np.broadcast_to(np.round(np.array([0.6, 0.3, 0.1]) * 255) / 255,
                                                                       (hit.sum(), 3)), atol=1e-6)
        assert np.all(g["albedo"][~hit] == 0) and np.all(g["normal"][~hit] == 0)
        cosang = np.clip(np.sum(g["normal"][hit] * nrm[hit], -1), -1, 1)
        assert np.degrees(np.arccos(cosang)).max() < 1.0          # 8-bit quantisation only
        np.testing.assert_allclose(np.linalg.norm(g["normal"][hit], axis=-1), 1, atol=1e-5)
    assert "depth" not in ds.gt[0]


def test_tensoir_without_ground_truth_and_bad_metadata(tmp_path):
    write_tensoir(tmp_path, "train", n=2, gt=False)
    assert load_dataset(tmp_path, "train").gt is None
    md = tmp_path / "train_001" / "metadata.json"
    m = json.loads(md.read_text())
    m["cam_transform_mat"] = ",".join(["1"] * 15 + ["x"])
    md.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"train_001/metadata.json: cam_transform_mat must be 16") as e:
        load_dataset(tmp_path, "train")
    _one_line(e)
    m["cam_transform_mat"] = ",".join(["0"] * 15 + ["1"])
    md.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"train_001/metadata.json: cam_transform_mat is singular"):
        load_dataset(tmp_path, "train")
    with pytest.raises(DatasetError, match=r"no TensoIR view folders test_\*/metadata.json \(splits here: train\)"):
        load_dataset(tmp_path, "test")


def sphere_field(r=48):
    """A Field holding the analytic sphere (soft occupancy), albedo (0.6, 0.3, 0.1)."""
    from npr_mi.field.grid import Field

    lo, hi = CENTRE - 1.6, CENTRE + 1.6
    g = (np.arange(r) + 0.5) / r
    zz, yy, xx = np.meshgrid(g, g, g, indexing="ij")            # grids are indexed (z, y, x)
    pts = lo + (hi - lo) * np.stack([xx, yy, zz], -1)
    sdf = np.linalg.norm(pts - CENTRE, axis=-1) - RADIUS + 0.1   # minus the soft edge's dilation
    sigma = (400.0 / (1.0 + np.exp(sdf / 0.02))).astype(np.float32)
    albedo = np.broadcast_to(np.array([0.6, 0.3, 0.1], np.float32), (r, r, r, 3)).copy()
    return Field(lo, hi, sigma, albedo, None, None, None, {})


def test_eval_scores_a_tensoir_dataset(tmp_path):
    """An analytic sphere field scored against TensoIR ground truth: normals and mask agree."""
    from npr_mi.eval import evaluate

    write_tensoir(tmp_path, "test", n=2, res=48)
    (tmp_path / "lights.json").write_text('[{"type": "constant", "radiance": [1, 1, 1]}]')
    ds = load_dataset(tmp_path, "test")
    rep = evaluate(sphere_field(), ds, split="test")
    assert rep["depth_rel_err"] is None
    assert rep["mask_iou"] > 0.93
    assert rep["normal_mae_deg"] < 5.0
    assert rep["albedo_psnr"] > 40.0      # the field's albedo is the ground truth's


# --------------------------------------------------------------------- masks ---
def test_rgb_images_without_a_mask_are_refused_naming_the_first_image(tmp_path):
    write_nerf(tmp_path, alpha=False)
    with pytest.raises(DatasetError, match=r"train/r_0.png: image has no alpha channel") as e:
        load_dataset(tmp_path)
    assert "--mask-from-background" in _one_line(e)
    # callers that need only the cameras may read such a dataset, and are told there is no mask
    ds = load_dataset(tmp_path, require_masks=False)
    assert ds.meta["mask_source"] == "none" and np.all(ds.masks == 1) and len(ds.cameras) == 3


def test_opaque_alpha_everywhere_is_refused(tmp_path):
    write_nerf(tmp_path)
    for p in (tmp_path / "train").glob("*.png"):
        img = iio.imread(p)
        img[..., 3] = 255
        iio.imwrite(p, img)
    with pytest.raises(DatasetError, match=r"r_0.png: the alpha channel is 1 in every pixel") as e:
        load_dataset(tmp_path)
    _one_line(e)


@pytest.mark.parametrize("color", ["white", "1,1,1", "#ffffff", (1.0, 1.0, 1.0)])
def test_mask_from_background(tmp_path, color):
    hits, _ = write_nerf(tmp_path, alpha=False)
    ds = load_dataset(tmp_path, mask_from_background=color, tolerance=0.02)
    assert ds.meta["mask_source"] == "background"
    np.testing.assert_array_equal(ds.masks, hits.astype(np.float32))


def test_mask_from_background_tolerance_on_jpeg(tmp_path):
    ref = write_nerfstudio(tmp_path, jpeg=True)
    hits = np.array([r[0] for r in ref])
    # JPEG ringing around the silhouette: a loose tolerance gets the mask back up to edge pixels
    ds = load_dataset(tmp_path, "all", mask_from_background="white", tolerance=0.15)
    assert np.mean((ds.masks > 0.5) != hits) < 0.02
    with pytest.raises(DatasetError, match="frame_00000.jpg: image has no alpha channel"):
        load_dataset(tmp_path, "all")


@pytest.mark.parametrize("bad", ["red", "1,1", "2,0,0", "#fffff", "nan,0,0"])
def test_bad_background_colour_names_the_option(bad):
    with pytest.raises(ValueError, match="--mask-from-background"):
        parse_color(bad)


# --------------------------------------------------------------------- paths ---
@pytest.mark.parametrize("path", ["../outside/r_0", "./train/../../outside/r_0", "ABS"])
def test_paths_leaving_the_dataset_are_refused(tmp_path, path):
    root = tmp_path / "ds"
    write_nerf(root)
    outside = tmp_path / "outside"
    write_nerf(tmp_path / "other", folder="x")
    outside.mkdir()
    (tmp_path / "other" / "x" / "r_0.png").rename(outside / "r_0.png")
    rel = str(outside / "r_0") if path == "ABS" else path
    tf = json.loads((root / "transforms_train.json").read_text())
    tf["frames"][1]["file_path"] = rel
    (root / "transforms_train.json").write_text(json.dumps(tf))
    with pytest.raises(DatasetError, match=r"transforms_train.json frames\[1\].file_path: .*--allow-outside-paths") as e:
        load_dataset(root)
    _one_line(e)
    ds = load_dataset(root, allow_outside_paths=True)
    assert ds.file_paths[1] == rel and len(ds) == 3


# ---------------------------------------------------------------- validation ---
def _nerf_with(tmp_path, edit):
    write_nerf(tmp_path)
    p = tmp_path / "transforms_train.json"
    tf = json.loads(p.read_text())
    edit(tf)
    p.write_text(json.dumps(tf))


def _setm(i, m):
    def f(tf):
        tf["frames"][i]["transform_matrix"] = m
    return f


_SING = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 4], [0, 0, 0, 1]]
_SHEAR = [[1, 0.3, 0, 0], [0, 1, 0, 0], [0, 0, 1, 4], [0, 0, 0, 1]]
_MIRROR = [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 4], [0, 0, 0, 1]]
_NAN = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, float("nan")], [0, 0, 0, 1]]


@pytest.mark.parametrize("edit,match", [
    (_setm(2, _SING), r"frames\[2\].transform_matrix of './train/r_2' is singular"),
    (_setm(1, _SHEAR), r"frames\[1\].transform_matrix of './train/r_1': rotation is not orthonormal"),
    (_setm(0, _MIRROR), r"frames\[0\].transform_matrix of './train/r_0': rotation is a reflection"),
    (_setm(1, _NAN), r"frames\[1\].transform_matrix of './train/r_1' has NaN or infinite entries"),
    (_setm(1, [[1, 0, 0], [0, 1, 0]]), r"frames\[1\].transform_matrix of './train/r_1' is not a 4x4 matrix"),
    (_setm(1, "eye"), r"frames\[1\].transform_matrix .* is not a 4x4 matrix"),
    (lambda tf: tf.update(camera_angle_x=None), r"camera_angle_x must be a number in \(0, pi\), got null"),
    (lambda tf: tf.update(camera_angle_x=-0.5), r"camera_angle_x must be a number in \(0, pi\), got -0.5"),
    (lambda tf: tf.update(camera_angle_x=math.pi), r"camera_angle_x must be a number in \(0, pi\)"),
    (lambda tf: tf.update(camera_angle_x="0.7"), r"camera_angle_x must be a number in \(0, pi\), got \"0.7\""),
    (lambda tf: tf["frames"][1].update(file_path=5), r"frames\[1\].file_path must be a non-empty string, got 5"),
    (lambda tf: tf["frames"][0].update(file_path=""), r"frames\[0\].file_path must be a non-empty string"),
    (lambda tf: tf.update(w=True), r"w must be a whole number"),
    (lambda tf: tf["frames"][0].update(file_path="a" * 5000), r"frames\[0\].file_path: cannot use 'aaa.*too long"),
])
def test_bad_transforms_are_one_line_naming_file_and_frame(tmp_path, edit, match):
    _nerf_with(tmp_path, edit)
    with pytest.raises(DatasetError, match=match) as e:
        load_dataset(tmp_path)
    assert "transforms_train.json" in _one_line(e)


def test_nearly_orthonormal_rotation_is_accepted(tmp_path):
    m = np.array(poses(1)[0])
    m[:3, :3] = np.round(m[:3, :3], 4)           # 4 printed digits, as some tools write
    _nerf_with(tmp_path, _setm(0, m.tolist()))
    assert len(load_dataset(tmp_path)) == 3


@pytest.mark.parametrize("content,match", [
    ("[1]", r"meta.json: expected a JSON object, got an array"),
    ('{"bbox": [[0, 0], [1, 1]]}', r"meta.json: bbox must be \[\[xmin"),
    ('{"bbox": [[0, 0, 0], [1, -1, 1]]}', r"meta.json: bbox must be .* max >= min"),
    ('{"all_diffuse": "yes"}', r"meta.json: all_diffuse must be true or false"),
    ("[" * 5000 + "]" * 5000, r"meta.json: not valid JSON \(nested deeper than"),
    ('{"a":' * 100 + "1" + "}" * 100, r"meta.json: not valid JSON \(nested deeper than 64"),
    (b"\xff\xfe\x00", r"meta.json: not valid JSON \(not UTF-8 text\)"),
])
def test_bad_meta_json(tmp_path, content, match):
    write_nerf(tmp_path)
    p = tmp_path / "meta.json"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(DatasetError, match=match) as e:
        load_dataset(tmp_path)
    _one_line(e)


def test_meta_bbox_is_exposed_as_a_hint(tmp_path):
    write_nerf(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({"bbox": [[-1, -2, -3], [1, 2, 3]]}))
    np.testing.assert_array_equal(load_dataset(tmp_path).bbox_hint, [[-1, -2, -3], [1, 2, 3]])
    (tmp_path / "meta.json").unlink()
    assert load_dataset(tmp_path).bbox_hint is None


def test_deeply_nested_transforms_and_lights(tmp_path):
    write_nerf(tmp_path)
    p = tmp_path / "transforms_train.json"
    good = p.read_text()
    p.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(DatasetError, match=r"transforms_train.json: not valid JSON \(nested deeper") as e:
        load_dataset(tmp_path)
    _one_line(e)
    p.write_text(good)
    (tmp_path / "lights.json").write_text('[{"type": "point", "position": ' + "[" * 3000 + "]" * 3000 + "}]")
    with pytest.raises(DatasetError, match=r"lights.json: not valid JSON \(nested deeper") as e:
        load_dataset(tmp_path)
    _one_line(e)


@pytest.mark.parametrize("lights,match", [
    ('{"type": "point"}', r"lights.json: expected a JSON list of lights, got an object"),
    ('[{"type": ["point"]}]', r"lights.json\[0\]: expected a dict with 'type'"),
    ('[{"type": "point", "position": [0, 0], "intensity": [1, 1, 1]}]', r"\[0\].position: expected 3 finite"),
    ('[{"type": "directional", "direction": [0, 0, 0], "irradiance": [1, 1, 1]}]', r"direction: must be a non-zero"),
    ('[{"type": "constant", "radiance": [1, NaN, 1]}]', r"\[0\].radiance: expected 3 finite numbers >= 0"),
    ('[{"type": "envmap", "filename": "../../x.exr", "scale": 1, "to_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],'
     '[0,0,0,1]]}]', r"\[0\].filename: path '../../x.exr' leaves the dataset folder"),
])
def test_bad_lights_json(tmp_path, lights, match):
    write_nerf(tmp_path)
    (tmp_path / "lights.json").write_text(lights)
    with pytest.raises(DatasetError, match=match) as e:
        load_dataset(tmp_path)
    _one_line(e)


def test_not_a_dataset_folder(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset folder") as e:
        load_dataset(tmp_path)
    _one_line(e)
    with pytest.raises(DatasetError, match="no such dataset folder"):
        load_dataset(tmp_path / "nope")


# ----------------------------------------------------------------------- CLI ---
def test_cli_fit_and_eval_pass_the_reader_options_down(tmp_path, capsys):
    from npr_mi.cli import main

    write_nerf(tmp_path / "ds", alpha=False)
    write_nerf(tmp_path / "ds", "test", alpha=False, n=2, seed=4)
    from npr_mi.field.io import save_field

    fake = tmp_path / "fit.npz"
    save_field(sphere_field(16), fake)
    for argv in (["fit", str(tmp_path / "ds"), str(tmp_path / "out.npz")], ["eval", str(fake), str(tmp_path / "ds")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "r_0.png: image has no alpha channel" in err[0], err
    # with the option the dataset loads, and eval goes on to find it has no ground truth
    assert main(["eval", str(fake), str(tmp_path / "ds"), "--mask-from-background", "white"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no ground truth" in err[0], err
    assert main(["fit", str(tmp_path / "ds"), str(tmp_path / "o.npz"), "--tolerance", "0.1"]) == 2
    assert "--tolerance" in capsys.readouterr().err
    assert main(["eval", str(fake), str(tmp_path / "ds"), "--mask-from-background", "pink"]) == 2
    assert "--mask-from-background" in capsys.readouterr().err
    assert not (tmp_path / "out.npz").exists() and not (tmp_path / "o.npz").exists()
