"""The held-out scenes (cow, teapot, rocker-arm: vertex-colour checkers) and the placed scene variants.

References independent of Mitsuba's shading: the checker is recomputed from the shipped OBJ with
the generator's formula, the ground-truth albedo is compared with the vertex colours interpolated
at a hit point found by a numpy ray-triangle intersection, and the placed scenes' boxes with the
requested half-size and centre.
"""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from npr_mi.data import load_dataset
from npr_mi.data.dataset import DatasetConfig, make_dataset
from npr_mi.data.groundtruth import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
COLOURED = ("cow", "teapot", "rocker-arm")
TINY = DatasetConfig(views=2, test_views=1, res=32, spp=4)


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("scenes_generate", SCENES / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def read_ply(path):
    """Positions (V, 3), colours (V, 3) and triangles (F, 3) of the generator's binary PLY layout."""
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    nv = int(next(ln for ln in header if ln.startswith("element vertex")).split()[-1])
    nf = int(next(ln for ln in header if ln.startswith("element face")).split()[-1])
    props = [ln.split()[-1] for ln in header if ln.startswith("property float")]
    assert props == ["x", "y", "z", "red", "green", "blue"]
    v = np.frombuffer(raw, dtype="<f4", count=6 * nv, offset=end).reshape(nv, 6)
    f = np.frombuffer(raw, dtype=[("n", "u1"), ("i", "<i4", 3)], count=nf, offset=end + 24 * nv)
    assert np.all(f["n"] == 3) and end + 24 * nv + 13 * nf == len(raw)
    return v[:, :3].astype(np.float64), v[:, 3:].astype(np.float64), f["i"].astype(np.int64)


def hit(o, d, verts, faces):
    """Nearest hit (t, triangle, barycentrics b1 b2) of one ray with a triangle mesh (Moller-Trumbore)."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    good = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
    assert good.any()
    k = int(np.argmin(np.where(good, t, np.inf)))
    return t[k], k, u[k], v[k]


def test_shipped_meshes_are_the_generator_output(gen):
    for name in COLOURED:
        v_obj, f_obj = gen.read_obj(SCENES / f"{name}.obj")
        v_ref = gen.normalise(v_obj)
        v, col, f = read_ply(SCENES / f"{name}.ply")
        assert np.array_equal(f, f_obj), name
        assert np.abs(v - v_ref).max() < 1e-6, name
        assert np.abs(v.min(0) + v.max(0)).max() < 1e-6 and abs(np.max(v.max(0) - v.min(0)) - 2) < 1e-6, name
        assert np.array_equal(col, gen.checker_colors(v_ref).astype(np.float32)), name
        # several cells on every mesh, each cell at least 8 voxels of a 128³ grid over the box
        assert len(np.unique(gen.checker_index(v_ref))) == 4, name
    assert gen.CHECKER_CELL >= 8 * 2.2 / 128


def test_checker_neighbours_differ(gen):
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, (2000, 3))
    i0 = gen.checker_index(p)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = gen.CHECKER_CELL
        assert np.all(gen.checker_index(p + step) != i0)
        assert np.all(gen.checker_index(p + 4 * step) == i0)  # period 4 cells along every axis
    assert len({tuple(c) for c in gen.CHECKER_PALETTE}) == 4


@pytest.mark.parametrize("name", COLOURED)
def test_coloured_scene_ground_truth_albedo_is_the_vertex_colour(gen, name, tmp_path):
    scene = load_scene(SCENES / f"{name}.xml")
    assert all(bool(np.all(sh.has_attribute("vertex_color"))) for sh in scene.shapes())
    out = make_dataset(SCENES / f"{name}.xml", tmp_path / name, TINY)
    meta = json.loads((out / "meta.json").read_text())
    assert all("\n" not in m["bsdf"] for m in meta["materials"])
    if name == "cow":
        assert meta["all_diffuse"] and meta["materials"][0]["bsdf"] == "SmoothDiffuse"
    if name == "teapot":
        assert meta["materials"][0]["bsdf"] == "TwoSidedBRDF(Principled)"
        assert abs(meta["materials"][0]["roughness"] - 0.35) < 1e-6
    verts, col, faces = read_ply(SCENES / f"{name}.ply")
    ds = load_dataset(out, "train")
    palette = gen.CHECKER_PALETTE
    hues, checked = set(), 0
    for cam, gt in zip(ds.cameras, ds.gt):
        m = gt["mask"] > 0.5
        alb = gt["albedo"][m]
        assert alb.std(0).max() > 0.05  # not a constant albedo
        d_pal = np.abs(alb[:, None, :] - palette[None]).max(-1)
        hues |= set(np.nonzero((d_pal < 1e-3).any(0))[0].tolist())
        # away from the silhouette: the 3x3 neighbourhood is on the object
        inner = m.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                inner &= np.roll(np.roll(m, dy, 0), dx, 1)
        ys, xs = np.nonzero(inner)
        o, d = cam.rays()
        for k in np.linspace(0, len(ys) - 1, 6).astype(int):
            y, x = ys[k], xs[k]
            t, tri, b1, b2 = hit(o[y, x], d[y, x], verts, faces)
            ref = (1 - b1 - b2) * col[faces[tri, 0]] + b1 * col[faces[tri, 1]] + b2 * col[faces[tri, 2]]
            assert abs(t - gt["depth"][y, x]) < 1e-3 * t, (name, y, x)
            assert np.abs(gt["albedo"][y, x] - ref).max() < 1e-3, (name, y, x, gt["albedo"][y, x], ref)
            checked += 1
    assert checked == 6 * len(ds.cameras)
    assert len(hues) >= 2, hues  # whole checker cells seen, in more than one hue


def test_every_placed_scene_has_the_requested_box(gen):
    names = sorted(p.name for p in (SCENES / "placed").glob("*.xml"))
    assert names == sorted(f"{s}_{p}.xml" for s in gen.PLACED_SCENES for p in gen.PLACEMENTS)
    for s in gen.PLACED_SCENES:
        canon = load_scene(SCENES / f"{s}.xml", spp=1, res=8).bbox()
        for p, (half, centre) in gen.PLACEMENTS.items():
            path = SCENES / "placed" / f"{s}_{p}.xml"
            assert path.read_text() == gen.placed_xml(SCENES / f"{s}.xml", half, centre, (canon.min, canon.max))
            bb = load_scene(path, spp=1, res=8).bbox()
            lo, hi = np.array(bb.min), np.array(bb.max)
            assert abs(np.max(hi - lo) / 2 - half) < 0.02 * half, (s, p)
            assert np.abs((lo + hi) / 2 - np.array(centre)).max() < 0.02 * half, (s, p)


@pytest.mark.parametrize("scene,placement", [("cow", "half0.5"), ("cow", "half1.5"), ("cow", "offset"),
                                             ("primitives", "half0.5")])
def test_placed_dataset_is_the_same_scene_moved(gen, scene, placement, tmp_path):
    """Cameras frame the box, so each view of a placed scene is the canonical view, moved."""
    cfg = DatasetConfig(views=1, test_views=1, res=24, spp=16)
    half, centre = gen.PLACEMENTS[placement]
    a = make_dataset(SCENES / f"{scene}.xml", tmp_path / "canon", cfg, lines=False)
    b = make_dataset(SCENES / "placed" / f"{scene}_{placement}.xml", tmp_path / "placed", cfg, lines=False)
    lo, hi = np.array(json.loads((b / "meta.json").read_text())["bbox"])
    assert abs(np.max(hi - lo) / 2 - half) < 0.02 * half
    assert np.abs((lo + hi) / 2 - np.array(centre)).max() < 0.02 * half
    da, db = load_dataset(a, "train"), load_dataset(b, "train")
    ma, mb = da.gt[0]["mask"] > 0.5, db.gt[0]["mask"] > 0.5
    assert ma.sum() > 20 and (ma & mb).sum() / (ma | mb).sum() > 0.95
    both = ma & mb
    assert np.abs(da.gt[0]["albedo"][both] - db.gt[0]["albedo"][both]).mean() < 0.01
    ratio = db.gt[0]["depth"][both] / da.gt[0]["depth"][both]
    assert np.abs(ratio - half).max() < 0.02 * half  # distances scale with the box
    # the same light on the object (point lights move and their intensity scales with the box²)
    assert np.abs(da.images[0][..., :3][both] - db.images[0][..., :3][both]).mean() < 0.03


def test_plain_copy_holds_only_transforms_and_rgba_images(tmp_path):
    from npr_mi.data.plain import plain_copy

    src = make_dataset(SCENES / "bunny.xml", tmp_path / "ds", DatasetConfig(views=2, test_views=1, res=16, spp=1),
                       lines=False)
    dst = plain_copy(src, tmp_path / "plain")
    files = sorted(str(p.relative_to(dst)) for p in dst.rglob("*") if p.is_file())
    assert files == ["test/r_0.png", "train/r_0.png", "train/r_1.png", "transforms_test.json",
                     "transforms_train.json"]
    tf = json.loads((dst / "transforms_train.json").read_text())
    assert set(tf) == {"camera_angle_x", "frames"} and all(set(f) == {"file_path", "transform_matrix"}
                                                           for f in tf["frames"])
    a, b = load_dataset(src, "train"), load_dataset(dst, "train")
    assert b.gt is None and not b.lights and "bbox" not in (b.meta or {})
    assert np.array_equal(a.images, b.images)
    assert all(np.allclose(ca.c2w, cb.c2w) for ca, cb in zip(a.cameras, b.cameras))
    # known lights: lights.json and the environment map it names come along, nothing else
    lit = plain_copy(src, tmp_path / "lit", lights=True)
    assert (lit / "lights.json").is_file() and (lit / "envmap.exr").is_file()
    assert load_dataset(lit, "train").lights == a.lights
    # a folder that is not empty is refused, and nothing is written
    with pytest.raises(ValueError, match="plain: exists and is not an empty folder"):
        plain_copy(src, dst)
    with pytest.raises(FileNotFoundError, match="no transforms_train.json"):
        plain_copy(tmp_path / "nothing", tmp_path / "x")
    assert not (tmp_path / "x").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "lit", "plain"]


@pytest.mark.parametrize("name", COLOURED)
def test_sky_variant_is_the_same_object_lit_by_the_sky_alone(gen, name):
    from npr_mi.data.lights import scene_lights

    path = SCENES / f"{name}-sky.xml"
    assert path.read_text() == gen.sky_xml(SCENES / f"{name}.xml")
    sky, base = load_scene(path, spp=1, res=8), load_scene(SCENES / f"{name}.xml", spp=1, res=8)
    assert [l["type"] for l in scene_lights(sky)] == ["envmap"]
    assert "envmap" not in {l["type"] for l in scene_lights(base)}
    np.testing.assert_array_equal(np.array(sky.bbox().min), np.array(base.bbox().min))
    np.testing.assert_array_equal(np.array(sky.bbox().max), np.array(base.bbox().max))
    assert [s.id() for s in sky.shapes()] == [s.id() for s in base.shapes()]


@pytest.mark.parametrize("name", COLOURED)
def test_point_variant_moves_the_sun_to_a_point_light(gen, name):
    from npr_mi.data.lights import scene_lights

    path = SCENES / f"{name}-point.xml"
    assert path.read_text() == gen.point_xml(SCENES / f"{name}.xml")
    lit, base = load_scene(path, spp=1, res=8), load_scene(SCENES / f"{name}.xml", spp=1, res=8)
    got, was = scene_lights(lit), scene_lights(base)
    assert sorted(l["type"] for l in got) == ["constant", "point"]
    assert sorted(l["type"] for l in was) == ["constant", "directional"]
    point = next(l for l in got if l["type"] == "point")
    sun = next(l for l in was if l["type"] == "directional")
    pos = np.asarray(point["position"])
    assert np.linalg.norm(pos) == pytest.approx(gen.POINT_DISTANCE, rel=1e-5)
    np.testing.assert_allclose(pos / np.linalg.norm(pos), -np.asarray(sun["direction"]) / np.linalg.norm(sun["direction"]),
                               atol=1e-5)  # where the sun came from
    np.testing.assert_allclose(point["intensity"], gen.POINT_INTENSITY)
    np.testing.assert_array_equal(np.array(lit.bbox().min), np.array(base.bbox().min))
    assert [s.id() for s in lit.shapes()] == [s.id() for s in base.shapes()]
    with pytest.raises(ValueError, match="expected one directional emitter"):
        gen.point_xml(SCENES / "bunny.xml")
