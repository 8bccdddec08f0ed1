"""Crease lines from the field's own normals (``--creases volume``): geometry, ridge/valley, robustness."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.data.gt_lines import mesh_lines
from npr_mi.edges import LinesConfig, lines_for_view
from npr_mi.edges.creases import RIDGE, VALLEY, CreaseConfig, crease_lines, crease_response, field_creases
from npr_mi.field.grid import Field
from npr_mi.field.march import render_aovs
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf
from npr_mi.metrics.lines import line_prf

FOV = np.radians(40.0)
B = 0.5  # half side of the cube
CORNER_VIEWS = [(2.6, 2.1, 3.0), (3.2, 1.6, -2.4), (-2.0, 2.8, 2.9)]


def box_sdf(lo, hi):
    c, b = 0.5 * (np.asarray(lo) + np.asarray(hi)), 0.5 * (np.asarray(hi) - np.asarray(lo))

    def f(p):
        q = np.abs(p - c) - b
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
    return f


@pytest.fixture(scope="module")
def cube_field():
    return field_from_sdf(box_sdf((-B,) * 3, (B,) * 3), res=32, sigma_max=200.0)


@pytest.fixture(scope="module")
def cube_scene():
    return mi.load_dict({"type": "scene", "c": {"type": "cube", "to_world": mi.ScalarTransform4f().scale(B)}})


def _aovs(field, cam):
    return render_aovs(field, cam, aovs=("depth", "opacity"))


@pytest.mark.parametrize("pos", CORNER_VIEWS)
def test_cube_corner_view_gives_its_visible_edges(cube_field, cube_scene, pos):
    # reference: the crease lines of the cube mesh itself (ray-cast visibility, 30° dihedral)
    cam = Camera(look_at(pos), 64, 64, FOV)
    gt = mesh_lines(cube_scene, cam, crease_deg=30.0)["crease"]
    assert gt.sum() > 35  # three edges meet at the near corner
    a = _aovs(cube_field, cam)
    r = field_creases(cube_field, cam, a["depth"], a["opacity"] > 0.5)
    prf = line_prf(r.lines, gt, tol=1.5)
    # measured: P 1.0, R 0.88-0.96 over these views
    assert prf.precision >= 0.95 and prf.recall >= 0.8, prf
    # convex edges: ridges; each line point carries its surface depth
    assert np.all(r.kind[r.lines] == RIDGE)
    assert np.all(r.kind[~r.lines] == 0)
    dist = np.linalg.norm(cam.origin)
    assert np.all((r.depth[r.lines] > dist - 1.0) & (r.depth[r.lines] < dist + 1.0))
    assert np.all(r.depth[~r.lines] == 0)
    # the dihedral angle of the cube (90°) is what the response measures on its edges
    assert np.median(r.angle[r.lines]) > 60.0


def test_no_creases_on_a_sphere():
    field = field_from_sdf(sphere_sdf(radius=0.6), res=32, sigma_max=200.0)
    for pos in ((0.4, 0.3, 4.0), (3.0, 2.0, -2.0)):
        cam = Camera(look_at(pos), 64, 64, FOV)
        a = _aovs(field, cam)
        r = field_creases(field, cam, a["depth"], a["opacity"] > 0.5)
        assert r.lines.sum() == 0
        inner = (a["opacity"] > 0.5) & (r.angle > 0)
        assert inner.sum() > 500
        # a sphere of radius R turns its normals by 2·asin(h/R) over the ±h stencil: 12° here
        # (h = 1 voxel = 0.0625); nothing reaches the 30° threshold
        expect = np.degrees(2.0 * np.arcsin(1.0 * 2.0 / 32 / 0.6))
        assert 0.75 * expect < np.median(r.angle[inner]) < 1.05 * expect
        assert np.percentile(r.angle[inner], 95) < 30.0


def test_ridges_and_valleys_of_an_l_block():
    # an L: a slab under a half-width block; the inner edge along z at x = y = 0 is concave
    slab, tower = box_sdf((-0.6, -0.6, -0.5), (0.6, 0.0, 0.5)), box_sdf((-0.6, 0.0, -0.5), (0.0, 0.6, 0.5))
    field = field_from_sdf(lambda p: np.minimum(slab(p), tower(p)), res=40, sigma_max=200.0)
    cam = Camera(look_at((2.4, 2.6, 3.2)), 80, 80, FOV)
    a = _aovs(field, cam)
    r = field_creases(field, cam, a["depth"], a["opacity"] > 0.5)
    # projected concave edge, sampled densely
    z = np.linspace(-0.45, 0.45, 200)
    px, _ = cam.project(np.stack([np.zeros_like(z), np.zeros_like(z), z], -1))
    ys, xs = np.nonzero(r.lines)
    d = np.min(np.hypot(xs[:, None] + 0.5 - px[None, :, 0], ys[:, None] + 0.5 - px[None, :, 1]), axis=1)
    near = d <= 1.5
    length = np.hypot(*(px[-1] - px[0]))  # ~15 px
    assert near.sum() >= 0.7 * length  # measured: 14 pixels
    kinds = r.kind[ys, xs]
    assert np.mean(kinds[near] == VALLEY) >= 0.8  # measured 0.93 (the end where it meets a ridge)
    assert np.mean(kinds[d > 3.0] == RIDGE) >= 0.9
    assert r.valleys.sum() == (r.kind == VALLEY).sum() and r.ridges.sum() == (r.kind == RIDGE).sum()


def test_crease_angle_thresholds_the_dihedral(cube_field):
    cam = Camera(look_at(CORNER_VIEWS[0]), 64, 64, FOV)
    a = _aovs(cube_field, cam)
    loose = field_creases(cube_field, cam, a["depth"], a["opacity"] > 0.5, crease_angle=30.0)
    strict = field_creases(cube_field, cam, a["depth"], a["opacity"] > 0.5, crease_angle=120.0, low=1.0)
    assert loose.lines.sum() > 30 and strict.lines.sum() == 0  # the cube's edges are 90°
    assert loose.config["crease_angle"] == 30.0 and strict.config["crease_angle"] == 120.0


def _kernel_hashes(fn):
    old = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # reading clears it
        fn()
        return [k["hash"] for k in dr.kernel_history((dr.KernelType.JIT,))]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, old)


def test_no_recompile_for_new_angle_offset_or_view(cube_field):
    # the first call at an image size records the frozen response kernel (its launches differ
    # from a replay's); every later view, angle and offset must replay the same kernels
    warm = Camera(look_at(CORNER_VIEWS[-1]), 48, 48, FOV)
    field_creases(cube_field, warm, _aovs(cube_field, warm)["depth"], crease_angle=60.0, offset=3.0)
    runs = []
    for pos, ang, off in zip(CORNER_VIEWS, (30.0, 45.0, 20.0), (1.0, 1.7, 2.5)):
        cam = Camera(look_at(pos), 48, 48, FOV)
        dep = _aovs(cube_field, cam)["depth"]
        runs.append(_kernel_hashes(lambda: field_creases(cube_field, cam, dep, crease_angle=ang, offset=off)))
    assert len(runs[0]) >= 1
    assert runs[0] == runs[1] == runs[2]


def test_empty_and_extreme_fields_stay_finite():
    cam = Camera(look_at((0.3, 0.2, 4.0)), 32, 32, FOV)
    empty = Field((-1, -1, -1), (1, 1, 1), np.zeros((16, 16, 16), np.float32))
    r = field_creases(empty, cam, np.zeros((32, 32)))
    assert r.lines.sum() == 0 and np.all(np.isfinite(r.angle)) and np.all(r.angle == 0)
    wild = np.random.default_rng(0).uniform(0, 1e30, (16, 16, 16)).astype(np.float32)
    wild[3, 4, 5], wild[8, 8, 8], wild[1, 2, 3] = np.nan, np.inf, -np.inf
    f = Field((-1, -1, -1), (1, 1, 1), wild)
    dep = np.full((32, 32), 3.0, np.float32)
    dep[0, :4] = [np.nan, np.inf, -1.0, 1e30]
    r = field_creases(f, cam, dep)
    assert np.all(np.isfinite(r.angle)) and np.all(np.isfinite(r.depth))
    assert np.all((r.angle >= 0) & (r.angle <= 180))
    a, k, s = crease_response(f, cam, dep)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(s)) and k.max() < 4


def test_bad_arguments(cube_field):
    cam = Camera(look_at((0.3, 0.2, 4.0)), 16, 16, FOV)
    dep = np.zeros((16, 16))
    for kw, name in (({"crease_angle": 0.0}, "crease_angle"), ({"crease_angle": 180.0}, "crease_angle"),
                     ({"offset": -1.0}, "offset"), ({"offset": float("nan")}, "offset"),
                     ({"low": 0.0}, "low"), ({"directions": 3}, "directions"), ({"normals": "x"}, "normals"),
                     ({"outline_margin": -1}, "outline_margin"), ({"min_pixels": 0}, "min_pixels"),
                     ({"along": 0}, "along"), ({"along": 1.5}, "along"),
                     ({"angle": 3.0}, "angle")):
        with pytest.raises(ValueError, match=name):
            field_creases(cube_field, cam, dep, **kw)
    with pytest.raises(ValueError, match="depth"):
        field_creases(cube_field, cam, np.zeros((8, 16)))
    with pytest.raises(ValueError, match="mask"):
        field_creases(cube_field, cam, dep, mask=np.ones((4, 4), bool))
    with pytest.raises(ValueError, match="angle/direction/mask"):
        crease_lines(np.zeros((4, 4)), np.zeros((4, 4)), np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="crease"):
        LinesConfig(creases="volume", crease={"angle": 3}).validate()
    with pytest.raises(ValueError, match="crease_angle"):
        LinesConfig(creases="volume", crease={"crease_angle": 200}).validate()
    assert CreaseConfig().validate().to_dict()["crease_angle"] == 30.0


def test_lines_for_view_volume_creases(cube_field, cube_scene):
    cam = Camera(look_at(CORNER_VIEWS[0]), 64, 64, FOV)
    out = lines_for_view(cube_field, cam, edges="scan-opacity", creases="volume")
    gt = mesh_lines(cube_scene, cam, crease_deg=30.0)
    assert line_prf(out["crease_lines"], gt["crease"]).f > 0.85
    assert not np.any(out["crease_lines"] & out["silhouette_lines"])
    assert out["crease"].shape == (64, 64) and out["crease"].max() == pytest.approx(1.0)
    assert np.all(out["crease_kind"][out["crease_lines"]] == RIDGE)
    np.testing.assert_array_equal(out["ridge"], out["crease"])  # convex edges only
    assert out["valley"].max() == 0.0
    cfg = LinesConfig(edges="none", creases="volume", crease={"crease_angle": 45.0}).validate()
    assert cfg.aovs() == ("depth", "opacity") and cfg.to_dict()["crease"] == {"crease_angle": 45.0}
    with pytest.raises(ValueError, match="field"):
        lines_for_view(None, cam, edges="none", creases="volume", aovs=_aovs(cube_field, cam))


@pytest.fixture(scope="module")
def cube_fit(tmp_path_factory, cube_field):
    from npr_mi.field.io import save_field

    p = tmp_path_factory.mktemp("fit") / "cube.npz"
    save_field(cube_field, p)
    return p


def _png(path):
    import imageio.v3 as iio

    return np.asarray(iio.imread(path), dtype=np.float32) / 255.0


def test_cli_volume_creases_in_the_styles(cube_fit, tmp_path):
    import json

    from npr_mi.cli import main

    common = ["--quiet", "render", str(cube_fit), "--views", "orbit:1", "--res", "48"]
    for style in ("gooch", "toon", "lines"):
        assert main(common + ["--style", style, "--edges", "none", "--out", str(tmp_path / f"{style}0")]) == 0
        assert main(common + ["--style", style, "--edges", "none", "--creases", "volume", "--crease-angle", "40",
                              "--out", str(tmp_path / style)]) == 0
    info = json.loads((tmp_path / "gooch" / "render.json").read_text())
    assert info["lines"]["creases"] == "volume" and info["lines"]["crease"] == {"crease_angle": 40.0}
    d = {}
    for style in ("gooch", "toon", "lines"):
        a = _png(tmp_path / f"{style}0" / f"{style}_000.png")[..., :3]
        b = _png(tmp_path / style / f"{style}_000.png")[..., :3]
        changed = np.abs(a - b).max(-1) > 0.05
        assert changed.sum() >= 8, style  # the edges this view sees are drawn (measured 12 px)
        d[style] = (a[changed].mean(), b[changed].mean())
    assert d["gooch"][1] > d["gooch"][0]  # Gooch: light creases
    assert d["toon"][1] < d["toon"][0] and d["toon"][1] < 0.3  # toon: black creases
    assert d["lines"][1] < d["lines"][0]  # lines: dark on white


@pytest.mark.parametrize("argv,msg", [
    (["--creases", "volume", "--crease-angle", "200"], "--crease-angle"),
    (["--creases", "volume", "--crease-angle", "wide"], "--crease-angle"),
    (["--creases", "sobel", "--crease-angle", "30"], "--crease-angle"),
])
def test_cli_bad_crease_angle(cube_fit, tmp_path, capsys, argv, msg):
    from npr_mi.cli import main

    assert main(["render", str(cube_fit), "--out", str(tmp_path / "o")] + argv) == 2
    err = capsys.readouterr().err
    assert msg in err and err.startswith("npr-mi: error:")
    assert not (tmp_path / "o").exists()


def test_both_sources_keep_only_what_grid_and_sigma_agree_on(cube_field):
    # a field with a stored normal grid (as a fit writes): "both" takes the smaller angle of the two
    from npr_mi.field.normals import smoothed_normals

    f = Field(cube_field.bbox_min, cube_field.bbox_max, cube_field.sigma)
    f.normal = smoothed_normals(f.sigma, 1.0, 20.0)
    cam = Camera(look_at(CORNER_VIEWS[0]), 64, 64, FOV)
    a = _aovs(f, cam)
    m = a["opacity"] > 0.5
    both = field_creases(f, cam, a["depth"], m)
    grid = field_creases(f, cam, a["depth"], m, normals="grid")
    cubic = field_creases(f, cam, a["depth"], m, normals="cubic")
    assert both.config["normals"] == "both"
    assert np.all(both.angle <= np.minimum(grid.angle, cubic.angle) + 1e-4)
    assert np.allclose(both.angle, np.minimum(grid.angle, cubic.angle), atol=1e-4)
    assert line_prf(both.lines, grid.lines, tol=1.5).f > 0.8  # the cube's edges are in both sources


def test_lines_only_response_gives_the_same_lines(cube_field):
    # full_angle=False measures σ's angle only where the grid's could still make a line pixel
    from npr_mi.field.normals import smoothed_normals

    f = Field(cube_field.bbox_min, cube_field.bbox_max, cube_field.sigma)
    f.normal = smoothed_normals(f.sigma, 1.0, 20.0)
    for pos in CORNER_VIEWS:
        cam = Camera(look_at(pos), 64, 64, FOV)
        a = _aovs(f, cam)
        m = a["opacity"] > 0.5
        full = field_creases(f, cam, a["depth"], m)
        fast = field_creases(f, cam, a["depth"], m, full_angle=False)
        assert full.lines.sum() > 30
        assert np.array_equal(full.lines, fast.lines) and np.array_equal(full.kind, fast.kind)
        # above the hysteresis level both hold the full response; below it the fast map only
        # bounds it from above
        lo = 0.7 * 30.0
        hi = fast.angle > lo
        np.testing.assert_array_equal(fast.angle[hi], full.angle[hi])
        assert np.all(fast.angle >= full.angle - 1e-6)
        assert np.all(full.angle[~hi] <= lo)
