"""Image-space detectors: Sobel/Canny on depth (silhouettes) and normal maps (creases)."""
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.edges.image import depth_edges, normal_edges, normalize_depth
from npr_mi.shading.field import analytic_sphere_aovs

FOV = np.radians(45.0)


def box_aovs(camera, half=0.5):
    """Exact depth / normal / opacity of an axis-aligned cube seen through pixel centres."""
    o, d = camera.rays()
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(d == 0, 1e-30, d)
        t0, t1 = (-half - o) * inv, (half - o) * inv
    tmin = np.minimum(t0, t1)
    tn = tmin.max(-1)
    tf = np.maximum(t0, t1).min(-1)
    hit = tf > tn
    axis = tmin.argmax(-1)
    n = np.zeros(o.shape)
    np.put_along_axis(n, axis[..., None], -np.sign(np.take_along_axis(d, axis[..., None], -1)), -1)
    return {"depth": np.where(hit, tn, 0.0).astype(np.float32),
            "normal": np.where(hit[..., None], n, 0.0).astype(np.float32),
            "opacity": hit.astype(np.float32)}


def outline(mask):
    P = np.pad(mask, 1)
    inner = P[:-2, 1:-1] & P[2:, 1:-1] & P[1:-1, :-2] & P[1:-1, 2:]
    return mask & ~inner


def dist_to(lines, ref):
    from scipy import ndimage

    return ndimage.distance_transform_edt(~ref)[lines]


@pytest.fixture(scope="module")
def sphere():
    cam = Camera(look_at((0.3, 0.4, 4.0)), 64, 64, FOV)
    return cam, analytic_sphere_aovs(cam, radius=0.8)


def test_normalize_depth(sphere):
    _, a = sphere
    dn, m, (lo, hi) = normalize_depth(a["depth"], a["opacity"], margin=0.5)
    assert np.isclose(dn[m].min(), 0) and np.isclose(dn[m].max(), 1)
    assert np.all(dn[~m] == 1.5)
    assert lo == pytest.approx(a["depth"][m].min()) and hi == pytest.approx(a["depth"][m].max())
    # a flat view (one depth) is defined
    dn, m, (lo, hi) = normalize_depth(np.where(m, 3.0, 0.0))
    assert lo == hi == 3.0 and np.all(np.isfinite(dn))
    # empty view
    dn, m, _ = normalize_depth(np.zeros((8, 8)), margin=0.5)
    assert not m.any() and np.all(dn == 1.5)


@pytest.mark.parametrize("method", ["sobel", "canny"])
def test_depth_edges_trace_the_sphere_outline(sphere, method):
    _, a = sphere
    gt = outline(a["opacity"] > 0.5)
    e = depth_edges(a["depth"], a["opacity"], method=method)
    assert e.sum() > 0.7 * gt.sum()
    assert dist_to(e, gt).max() <= 1.5           # no interior lines on the smooth sphere
    assert np.mean(dist_to(gt, e) <= 1.5) > 0.95  # and the whole outline is found


@pytest.mark.parametrize("method", ["sobel", "canny"])
def test_normal_edges_find_cube_creases(method):
    cam = Camera(look_at((2.2, 1.7, 3.0)), 64, 64, FOV)
    a = box_aovs(cam)
    m = a["opacity"] > 0.5
    # ground truth: where the face label changes inside the object
    lab = np.argmax(np.abs(a["normal"]), -1) * 2 + (a["normal"].sum(-1) > 0)
    lab = np.where(m, lab, -1)
    P = np.pad(lab, 1, constant_values=-1)
    change = np.zeros_like(m)
    for q in (P[:-2, 1:-1], P[2:, 1:-1], P[1:-1, :-2], P[1:-1, 2:]):
        change |= (q != lab) & (q >= 0)
    creases = change & m
    e = normal_edges(a["normal"], a["opacity"], method=method)
    assert e.sum() > 10
    assert dist_to(e, creases).max() <= 1.5
    assert np.mean(dist_to(creases & ~outline(m), e) <= 2.0) > 0.8
    # flat faces and the outline carry no crease line
    assert not (e & outline(m)).any()
    # no creases on a smooth sphere
    sc = Camera(look_at((0.0, 0.0, 4.0)), 64, 64, FOV)
    s = analytic_sphere_aovs(sc, radius=0.8)
    assert normal_edges(s["normal"], s["opacity"], method=method).sum() == 0


def test_depth_edges_scale_invariant(sphere):
    _, a = sphere
    e1 = depth_edges(a["depth"], a["opacity"])
    e2 = depth_edges(a["depth"] * 100.0, a["opacity"])
    assert np.array_equal(e1, e2)


def test_empty_and_bad_input():
    assert not depth_edges(np.zeros((16, 16))).any()
    assert not normal_edges(np.zeros((16, 16, 3))).any()
    with pytest.raises(ValueError, match="method"):
        depth_edges(np.ones((8, 8)), method="laplace")
    with pytest.raises(ValueError, match="depth"):
        depth_edges(np.ones((8, 8, 3)))
    with pytest.raises(ValueError, match="normal"):
        normal_edges(np.ones((8, 8)))
    with pytest.raises(ValueError, match="mask"):
        depth_edges(np.ones((8, 8)), mask=np.ones((4, 4)))
    with pytest.raises(ValueError, match="threshold"):
        depth_edges(np.ones((8, 8)), threshold=-1)


def test_occluding_contours_are_not_creases():
    # a small sphere in front of a big one: normals jump where depth jumps
    cam = Camera(look_at((0.0, 0.0, 4.0)), 64, 64, FOV)
    big = analytic_sphere_aovs(cam, center=(0.0, 0.0, -0.5), radius=0.9)
    small = analytic_sphere_aovs(cam, center=(0.15, 0.1, 0.8), radius=0.3)
    front = (small["opacity"] > 0) & ((big["opacity"] == 0) | (small["depth"] < big["depth"]))
    depth = np.where(front, small["depth"], big["depth"])
    normal = np.where(front[..., None], small["normal"], big["normal"])
    op = np.maximum(big["opacity"], small["opacity"])
    rim = outline(front)
    for method, kw in (("sobel", {}), ("canny", {"low": 0.5, "high": 1.0})):
        blind = normal_edges(normal, op, method=method, **kw)
        assert (blind & ndi_dilate(rim)).sum() > 5         # without depth the contour reads as a crease
        seen = normal_edges(normal, op, method=method, depth=depth, **kw)
        assert (seen & ndi_dilate(rim, 2)).sum() == 0     # with depth, nothing near the contour
    assert normal_edges(normal, op, depth=depth).sum() == 0


def ndi_dilate(m, it=1):
    from scipy import ndimage

    return ndimage.binary_dilation(m, iterations=it)
