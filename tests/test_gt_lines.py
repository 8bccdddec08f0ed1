"""Ground-truth lines from meshes, checked against hand-computed cases."""
import math

import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data import Camera, look_at
from npr_mi.data.gt_lines import _scene_meshes, edge_adjacency, intersection_lines, mesh_lines

FOV = math.radians(45.0)


def make_mesh(name, v, f):
    v = np.asarray(v, np.float32)
    f = np.asarray(f, np.uint32)
    m = mi.Mesh(name, len(v), len(f), has_vertex_normals=False, has_vertex_texcoords=False)
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(v.ravel())
    p["faces"] = mi.UInt32(f.ravel())
    p.update()
    return m


def uv_sphere(radius=1.0, n_lon=96, n_lat=48, center=(0.0, 0.0, 0.0)):
    """UV sphere with a duplicated seam column and duplicated pole vertices (as OBJ files have)."""
    th = np.linspace(0.0, np.pi, n_lat + 1)
    ph = np.linspace(0.0, 2 * np.pi, n_lon + 1)               # last column duplicates the first
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    v = v * radius + np.asarray(center)
    i, j = np.meshgrid(np.arange(n_lat), np.arange(n_lon), indexing="ij")
    a = i * (n_lon + 1) + j
    b, c, d = a + 1, a + n_lon + 1, a + n_lon + 2
    f = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return v, f


def square_outline(res, lo, hi):
    """1-px outline of the axis-aligned square [lo, hi]^2 (pixel units): each side covers the
    pixel columns (rows) whose centre it crosses, so the corner pixels stay empty."""
    m = np.zeros((res, res), bool)
    span = np.arange(math.ceil(lo - 0.5), math.ceil(hi - 0.5))
    a, b = math.floor(lo), math.floor(hi)
    m[a, span] = m[b, span] = m[span, a] = m[span, b] = True
    return m


def cube_scene():
    return mi.load_dict({"type": "scene", "cube": {"type": "cube"}})


def pixel_centres(mask):
    ys, xs = np.nonzero(mask)
    return np.stack([xs + 0.5, ys + 0.5], -1)


def seg_dist(p, a, b):
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def test_edge_adjacency_of_split_cube():
    cube = mi.load_dict({"type": "cube"})
    v = np.asarray(cube.vertex_positions_buffer()).reshape(-1, 3)
    f = np.asarray(cube.faces_buffer()).reshape(-1, 3)
    assert len(v) == 24                                # split per face in Mitsuba
    me = edge_adjacency(v, f)
    assert len(me.vertices) == 8
    assert len(me.edges) == 18                         # 12 cube edges + 6 face diagonals
    assert np.all(me.face_count == 2) and np.all(me.face1 >= 0)
    assert not me.flip1.any()
    np.testing.assert_allclose(np.sort(me.cos_dihedral), [0.0] * 12 + [1.0] * 6, atol=1e-6)


def test_edge_adjacency_validates():
    with pytest.raises(ValueError, match="faces"):
        edge_adjacency(np.zeros((3, 3)), np.array([[0, 1, 5]]))
    with pytest.raises(ValueError, match="vertices"):
        edge_adjacency(np.zeros((3, 2)), np.array([[0, 1, 2]]))


def test_cube_face_on_is_its_outline():
    D, res = 4.5, 64
    cam = Camera(look_at((0.0, 0.0, D)), res, res, FOV)
    out = mesh_lines(cube_scene(), cam)
    h = cam.focal * 1.0 / (D - 1.0)                    # front face half-size in pixels
    expected = square_outline(res, res / 2 - h, res / 2 + h)
    assert expected.sum() == 4 * 44                    # sides from 9.93 to 54.07 px
    np.testing.assert_array_equal(out["silhouette"], expected)
    assert out["crease"].sum() == 0 and out["border"].sum() == 0
    d = out["depth"]
    assert np.isnan(d[~expected]).all()
    # line points lie on the front face rim: between D-1 and the corner distance
    assert d[expected].min() >= D - 1 - 1e-4
    assert d[expected].max() <= math.sqrt((D - 1) ** 2 + 2) + 1e-4


def test_cube_from_corner_crease_count():
    D, res = 9.0, 256
    cam = Camera(look_at(np.ones(3) * D / math.sqrt(3.0)), res, res, FOV)
    out = mesh_lines(cube_scene(), cam)
    corner = np.array([[1.0, 1.0, 1.0]])
    ends = np.array([[-1.0, 1, 1], [1, -1, 1], [1, 1, -1]])
    pc, _ = cam.project(corner)
    pe, _ = cam.project(ends)
    # an 8-connected 1-px line covers max(|dx|, |dy|) pixels of its projection; the pixel
    # where each crease meets the silhouette hexagon belongs to the silhouette
    expected = np.abs(pe - pc).max(axis=1).sum() - 3
    n = out["crease"].sum()
    assert abs(n - expected) <= 0.02 * expected, (n, expected)
    # every crease pixel lies on one of the three projected edges
    p = pixel_centres(out["crease"])
    dist = np.min([seg_dist(p, pc[0], e) for e in pe], axis=0)
    assert dist.max() <= 1.0
    # the silhouette is the hexagon through the other six corners
    hexa = np.array([[1, -1, -1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1], [-1, 1, -1], [1, 1, -1]], float)
    ph, _ = cam.project(hexa)
    sil = pixel_centres(out["silhouette"])
    dsil = np.min([seg_dist(sil, ph[i], ph[(i + 1) % 6]) for i in range(6)], axis=0)
    assert dsil.max() <= 1.0
    perim = np.abs(ph - np.roll(ph, -1, axis=0)).max(axis=1).sum()
    assert abs(out["silhouette"].sum() - perim) <= 0.02 * perim
    assert out["border"].sum() == 0


def _check_circle(mask, cam, r, D):
    rho = cam.focal * r / math.sqrt(D * D - r * r)     # tangent cone, not r f / D
    p = pixel_centres(mask) - np.array([cam.width / 2, cam.height / 2])
    rad = np.linalg.norm(p, axis=1)
    assert np.abs(rad - rho).max() <= 1.0, (rad.min(), rad.max(), rho)
    ang = np.arctan2(p[:, 1], p[:, 0])
    hist, _ = np.histogram(ang, bins=90, range=(-np.pi, np.pi))
    assert hist.min() >= 1                             # closed curve, no visibility holes
    # an 8-connected circle has about 4 sqrt(2) rho pixels
    assert abs(mask.sum() - 4 * math.sqrt(2) * rho) <= 0.05 * 4 * math.sqrt(2) * rho


def test_sphere_mesh_silhouette_is_analytic_circle():
    r, D, res = 1.0, 3.0, 96
    v, f = uv_sphere(r)
    scene = mi.load_dict({"type": "scene", "s": make_mesh("s", v, f)})
    cam = Camera(look_at((D * 0.6, D * 0.48, D * 0.64)), res, res, FOV)   # |origin| = D
    out = mesh_lines(scene, cam)
    _check_circle(out["silhouette"], cam, r, D)
    # welded seam: no border; fine tessellation: no crease
    assert out["border"].sum() == 0 and out["crease"].sum() == 0
    # the mesh contour zig-zags around the tangent circle by about one edge (0.065)
    dd = out["depth"][out["silhouette"]]
    np.testing.assert_allclose(dd, math.sqrt(D * D - r * r), atol=0.05)


def test_analytic_sphere_silhouette():
    r, D, res = 0.8, 3.0, 96
    scene = mi.load_dict({"type": "scene", "s": {"type": "sphere", "radius": r}})
    cam = Camera(look_at((0.0, 0.0, D)), res, res, FOV)
    out = mesh_lines(scene, cam)
    _check_circle(out["silhouette"], cam, r, D)
    np.testing.assert_allclose(out["depth"][out["silhouette"]], math.sqrt(D * D - r * r), rtol=1e-3)


def test_occluder_hides_lines():
    D, res = 4.5, 64
    cam = Camera(look_at((0.0, 0.0, D)), res, res, FOV)
    ball_c = np.array([2.5 / 3.5, 2.5 / 3.5, 2.0])     # in front of the cube's corner (1, 1, 1)
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube"},
                          "ball": {"type": "sphere", "center": ball_c.tolist(), "radius": 0.4}})
    alone = mesh_lines(cube_scene(), cam)["silhouette"]
    out = mesh_lines(scene, cam)
    # pixels of the cube outline inside the ball's projected disk disappear
    pc, dc = cam.project(ball_c[None])
    rho = cam.focal * 0.4 / math.sqrt(dc[0] ** 2 - 0.16)
    p = pixel_centres(alone)
    dist = np.linalg.norm(p - pc[0], axis=1)
    ys, xs = np.nonzero(alone)
    inside, outside = dist < rho - 1.5, dist > rho + 1.5
    assert inside.sum() > 10
    assert not out["silhouette"][ys[inside], xs[inside]].any()
    assert out["silhouette"][ys[outside], xs[outside]].all()
    # the ball draws its own silhouette circle
    ps = pixel_centres(out["silhouette"] & ~alone)
    assert np.abs(np.linalg.norm(ps - pc[0], axis=1) - rho).max() <= 1.5


def test_open_quad_border_and_inconsistent_winding():
    v = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]
    D, res = 4.0, 64
    cam = Camera(look_at((0.0, 0.0, D)), res, res, FOV)
    for faces in ([[0, 1, 2], [0, 2, 3]], [[0, 1, 2], [0, 3, 2]]):    # second: one face flipped
        scene = mi.load_dict({"type": "scene", "q": make_mesh("q", v, faces)})
        out = mesh_lines(scene, cam)
        h = cam.focal / D
        expected = square_outline(res, res / 2 - h, res / 2 + h)
        np.testing.assert_array_equal(out["border"], expected)
        assert out["silhouette"].sum() == 0 and out["crease"].sum() == 0   # diagonal not drawn


def test_crease_threshold_and_camera_inside_near_plane():
    # a coarse sphere has dihedral angles of ~12 degrees: creases at 5, none at 30
    v, f = uv_sphere(1.0, n_lon=30, n_lat=15)
    scene = mi.load_dict({"type": "scene", "s": make_mesh("s", v, f)})
    cam = Camera(look_at((0.0, 0.5, 3.0)), 48, 48, FOV)
    assert mesh_lines(scene, cam, crease_deg=5.0)["crease"].sum() > 100
    assert mesh_lines(scene, cam, crease_deg=30.0)["crease"].sum() == 0
    # a camera inside the cube sees every crease from within; segments behind it are clipped
    inside = Camera(look_at((0.0, 0.0, 0.5), (0.0, 0.0, -1.0)), 48, 48, math.radians(100))
    out = mesh_lines(cube_scene(), inside)
    assert out["crease"].sum() > 0 and out["silhouette"].sum() == 0
    assert np.isfinite(out["depth"][out["crease"]]).all()


def test_camera_looking_away_and_emitter_meshes():
    away = Camera(look_at((0.0, 0.0, 4.0), (0.0, 0.0, 8.0)), 32, 32, FOV)
    out = mesh_lines(cube_scene(), away)
    assert not (out["silhouette"] | out["crease"] | out["border"]).any()
    assert np.isnan(out["depth"]).all()
    # an emitting mesh occludes but draws lines only when asked to
    lamp = mi.load_dict({"type": "scene", "lamp": {"type": "cube", "emitter": {"type": "area"}}})
    cam = Camera(look_at((0.0, 0.0, 4.5)), 64, 64, FOV)
    with pytest.raises(ValueError, match="scene"):
        mesh_lines(lamp, cam)
    np.testing.assert_array_equal(mesh_lines(lamp, cam, include_emitters=True)["silhouette"],
                                  mesh_lines(cube_scene(), cam)["silhouette"])


def test_mesh_lines_validates_arguments():
    cam = Camera(look_at((0.0, 0.0, 4.0)), 16, 16, FOV)
    with pytest.raises(ValueError, match="scene"):
        mesh_lines(mi.load_dict({"type": "scene"}), cam)
    with pytest.raises(ValueError, match="crease_deg"):
        mesh_lines(cube_scene(), cam, crease_deg=200)
    with pytest.raises(ValueError, match="camera"):
        mesh_lines(cube_scene(), "cam")
    with pytest.raises(ValueError, match="samples_per_pixel"):
        mesh_lines(cube_scene(), cam, samples_per_pixel=0)


# ------------------------------------------------------------ intersection lines ---
def _boxes(*boxes):
    """A scene of cubes, each ``(scale (3,), translate (3,), rotate_z_deg)``."""
    d = {"type": "scene"}
    for i, (sc, tr, rz) in enumerate(boxes):
        T = mi.ScalarTransform4f().translate(list(tr)).rotate([0, 0, 1], rz).scale(list(sc))
        d[f"box{i}"] = {"type": "cube", "to_world": T}
    return mi.load_dict(d)


def _segments(scene, crease_deg=30.0):
    meshes, _ = _scene_meshes(scene, False)
    return intersection_lines(meshes, crease_deg)


SLAB = ((1.5, 0.2, 1.5), (0.0, 0.0, 0.0), 0.0)               # top face at y = 0.2


def test_intersection_lines_of_a_box_through_a_slab():
    a, b = _segments(_boxes(SLAB, ((0.4, 0.4, 0.4), (0.0, 0.0, 0.0), 0.0)))
    # the small box's four sides cross the slab's top and bottom faces: two squares of side 0.8
    assert np.sum(np.linalg.norm(b - a, axis=1)) == pytest.approx(2 * 4 * 0.8, rel=1e-6)
    for p in (a, b):
        np.testing.assert_allclose(np.abs(p[:, 1]), 0.2, atol=1e-6)
        on_side = np.isclose(np.abs(p[:, 0]), 0.4, atol=1e-6) | np.isclose(np.abs(p[:, 2]), 0.4, atol=1e-6)
        assert on_side.all() and np.abs(p[:, [0, 2]]).max() <= 0.4 + 1e-6
    # in a view, the two sides that face the camera meet the slab's top along crease lines
    res = 128
    cam = Camera(look_at((2.0, 3.0, 2.5)), res, res, FOV)
    crease = mesh_lines(_boxes(SLAB, ((0.4, 0.4, 0.4), (0.0, 0.0, 0.0), 0.0)), cam)["crease"]
    ends, _ = cam.project(np.array([[0.4, 0.2, -0.4], [0.4, 0.2, 0.4], [-0.4, 0.2, 0.4]]))
    p = pixel_centres(crease)
    near = np.minimum(seg_dist(p, ends[0], ends[1]), seg_dist(p, ends[1], ends[2])) <= 1.0
    expected = np.abs(ends[1] - ends[0]).max() + np.abs(ends[2] - ends[1]).max()
    assert abs(near.sum() - expected) <= 4, (near.sum(), expected)   # no mesh edge lies there


def test_intersection_lines_where_parts_touch_and_at_shallow_angles():
    # a box standing on the slab meets it along its bottom square; its coplanar bottom draws nothing
    a, b = _segments(_boxes(SLAB, ((0.4, 0.4, 0.4), (0.0, 0.6, 0.0), 0.0)))
    assert np.sum(np.linalg.norm(b - a, axis=1)) == pytest.approx(4 * 0.8, rel=1e-6)
    np.testing.assert_allclose(a[:, 1], 0.2, atol=1e-6)
    # a sheet through the slab's top at 10 degrees bends the surface by less than the crease angle
    for deg, crease_deg, n in ((10.0, 30.0, 0), (10.0, 5.0, 2), (45.0, 30.0, 2)):
        t = math.radians(deg)
        sheet = make_mesh("sheet", [[-math.cos(t), 0.2 - math.sin(t), -1], [math.cos(t), 0.2 + math.sin(t), -1],
                                    [math.cos(t), 0.2 + math.sin(t), 1], [-math.cos(t), 0.2 - math.sin(t), 1]],
                          [[0, 2, 1], [0, 3, 2]])
        slab = _boxes(SLAB).shapes()[0]
        a, b = _segments(mi.load_dict({"type": "scene", "slab": slab, "sheet": sheet}), crease_deg)
        assert len(a) >= n and (n == 0) == (len(a) == 0), (deg, crease_deg, len(a))
        if n:  # across the slab's top (z = -1 .. 1), and at 45 degrees across its bottom too
            assert np.sum(np.linalg.norm(b - a, axis=1)) == pytest.approx(2.0 if deg < 30 else 4.0, rel=1e-6)
    # one part alone, or two parts far apart: nothing
    assert len(_segments(_boxes(SLAB))[0]) == 0
    assert len(_segments(_boxes(SLAB, ((0.4, 0.4, 0.4), (0.0, 3.0, 0.0), 0.0)))[0]) == 0


def test_intersection_lines_do_not_depend_on_the_pair_blocks(monkeypatch):
    import npr_mi.data.gt_lines as gl

    scene = _boxes(SLAB, ((0.4, 0.4, 0.4), (0.0, 0.0, 0.0), 0.0), ((0.3, 0.3, 0.3), (0.9, 0.3, 0.2), 20.0))
    a, b = _segments(scene)
    gl._ISECT_CACHE.clear()
    monkeypatch.setattr(gl, "_PAIR_CHUNK", 5)                # a few pairs per block
    a5, b5 = _segments(scene)
    def key(p, q):  # the segments as rows, in one order
        r = np.round(np.concatenate([p, q], 1), 9)
        return r[np.lexsort(r.T[::-1])]

    assert len(a) > 16 and len(a5) == len(a)
    np.testing.assert_allclose(key(a5, b5), key(a, b))
