"""The volumetric silhouette scan: faithfulness to the slice sweep, geometry and stability."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.edges.scan import ScanConfig, scan
from npr_mi.field.grid import Field
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf

FOV = np.radians(45.0)
R = 0.6


@pytest.fixture(scope="module")
def sphere_field():
    # sharp shell (a quarter voxel) so the field's own outline sits on the sphere
    return field_from_sdf(sphere_sdf(radius=R), res=64, sigma_max=200.0, shell=0.25 * 2.0 / 64)


@pytest.fixture(scope="module")
def cam():
    return Camera(look_at((0.4, 0.3, 4.4)), 64, 64, FOV)


def circle_error_px(camera, mask, radius=R, center=(0.0, 0.0, 0.0)):
    """Signed distance (px, + outside) of pixel centres in ``mask`` from the sphere's analytic outline."""
    ys, xs = np.nonzero(mask)
    dirs = camera.pixel_directions(np.stack([xs + 0.5, ys + 0.5], -1))
    to_c = np.asarray(center) - camera.origin
    dist = np.linalg.norm(to_c)
    ang = np.arccos(np.clip(dirs @ (to_c / dist), -1.0, 1.0))
    return (np.tan(ang) - np.tan(np.arcsin(radius / dist))) * camera.focal, ang


def assert_on_circle(camera, sil, tol=1.0):
    """Every line pixel lies within ``tol`` px of the analytic outline (distance from the circle to
    the nearest point of the pixel's square), and the line closes around the disc."""
    err, _ = circle_error_px(camera, sil)
    assert sil.sum() > 40
    c, _ = camera.project(np.zeros((1, 3)))
    ys, xs = np.nonzero(sil)
    theta = np.arctan2(ys + 0.5 - c[0, 1], xs + 0.5 - c[0, 0])
    half = 0.5 * (np.abs(np.cos(theta)) + np.abs(np.sin(theta)))  # square's support along the normal
    gap = np.maximum(np.abs(err) - half, 0.0)
    assert gap.max() <= tol, (err.min(), err.max())
    # silhouette pixels sit just outside the coverage: centres 0..1.5 px out on average
    assert 0.0 <= err.mean() <= 1.5, err.mean()
    # closed outline: every direction around the centre holds a silhouette pixel
    hist, _ = np.histogram(theta, bins=24, range=(-np.pi, np.pi))
    assert hist.min() >= 1


@pytest.mark.parametrize("mode,kw", [("opacity", {}), ("sigma", {"sigma_min": 100.0})])
def test_sphere_on_analytic_circle(sphere_field, cam, mode, kw):
    r = scan(sphere_field, cam, mode=mode, **kw)
    assert_on_circle(cam, r.silhouette)
    # silhouette points are met where the neighbouring rim rays first enter the sphere:
    # between the sphere's nearest point and the tangent point
    d = np.linalg.norm(cam.origin)
    dep = r.depth[r.silhouette]
    assert dep.min() >= d - R - 0.05 and dep.max() <= np.sqrt(d * d - R * R) + 0.05
    assert np.all(r.depth[~r.silhouette] == 0)
    # no silhouette inside the disc (the sphere's front surface is smooth)
    err, _ = circle_error_px(cam, r.occupied)
    assert err.max() <= 1.0
    assert not (r.silhouette & r.occupied).any()
    # work skipping: fewer lookups than a fixed full-box sweep
    assert 0 < r.lookups < 0.5 * r.lookups_full_box


@pytest.mark.parametrize("mode,kw", [("opacity", {}), ("sigma", {"sigma_min": 100.0})])
@pytest.mark.parametrize("n", [1, 10_000])
def test_one_and_ten_thousand_slices(sphere_field, cam, mode, kw, n):
    r = scan(sphere_field, cam, mode=mode, n_slices=n, **kw)
    assert r.n_slices == n
    assert np.all(np.isfinite(r.depth)) and np.all(np.isfinite(r.surface_depth))
    assert_on_circle(cam, r.silhouette)


def test_step_does_not_change_alpha_meaning():
    # a soft fog-like blob: the continuation test depends on the α convention
    f = field_from_sdf(sphere_sdf(radius=0.5), res=32, sigma_max=30.0, shell=0.08)
    cam = Camera(look_at((0.0, 0.0, 4.5)), 48, 48, FOV)
    a = scan(f, cam, step=0.004, alpha_min=0.2)
    b = scan(f, cam, step=0.032, alpha_min=0.2)
    assert a.silhouette.sum() > 20
    inter = (a.silhouette & b.silhouette).sum()
    assert inter / max(a.silhouette.sum(), b.silhouette.sum()) > 0.8
    # accumulated opacity and coverage do not depend on the step either
    assert (a.occupied ^ b.occupied).sum() <= 0.05 * a.occupied.sum()
    # whereas the literal per-slice α of the method changes meaning with the step
    la = scan(f, cam, step=0.004, alpha_min=0.2, alpha_length="step")
    lb = scan(f, cam, step=0.032, alpha_min=0.2, alpha_length="step")
    assert (la.silhouette & lb.silhouette).sum() < 0.6 * max(la.silhouette.sum(), lb.silhouette.sum())


def _reference_sweep(field, camera, r: "ScanResult", cfg: ScanConfig):
    """The method as written: one slice at a time over the whole image (numpy)."""
    o, d = camera.rays()
    h, w = camera.height, camera.width
    n = r.n_slices
    t = r.t_range[0] + (np.arange(n) + 0.5) * r.step
    p = o.reshape(-1, 1, 3) + d.reshape(-1, 1, 3) * t[None, :, None]
    p = p.reshape(-1, 3).astype(np.float32)
    sig = field.eval_sigma(mi.Point3f(*[mi.Float(p[:, k].copy()) for k in range(3)]))
    sig = np.asarray(sig, dtype=np.float64).reshape(h, w, n)
    sig[sig <= r.config["sigma_eps"]] = 0.0  # the world density the scan resolved its default to
    ell = np.min(field.voxel_size)
    A = np.zeros((h, w))
    ever = np.zeros((h, w), bool)
    sprev = np.zeros((h, w), bool)
    occ = np.zeros((h, w, n), bool)
    for i in range(n):
        s_i = sig[..., i]
        if cfg.mode == "sigma":
            S = s_i >= cfg.sigma_min
        else:
            A = A + (1 - np.exp(-s_i * r.step)) * (1 - A)
            S = np.where(ever, sprev & ((1 - np.exp(-s_i * ell)) > cfg.alpha_min * A), A > cfg.A_min)
        ever |= S
        sprev = S
        occ[..., i] = S
    # the depth-jump rule: jump threshold per pixel (world units) at its own first surface
    big = 10 * n
    first = np.where(occ.any(-1), occ.argmax(-1), big)
    fp = np.linalg.norm(d - np.concatenate([d[:, 1:], d[:, -2:-1]], axis=1), axis=-1)  # right (last: left) ray
    Fp = np.pad(first, 1, constant_values=big)
    fn = [Fp[:-2, 1:-1], Fp[2:, 1:-1], Fp[1:-1, :-2], Fp[1:-1, 2:]]  # up, down, left, right
    near = np.minimum.reduce(fn)
    opp = np.where(fn[0] == near, fn[1], np.where(fn[1] == near, fn[0], np.where(fn[2] == near, fn[3], fn[2])))
    slope = np.where(opp < big, np.abs(opp - first), np.inf) * r.step
    t_first = r.t_range[0] + (first + 0.5) * r.step
    if cfg.jump is None:
        gap = np.full((h, w), np.inf)
    else:
        gap = np.maximum.reduce([cfg.jump * t_first * fp, np.full((h, w), cfg.jump_voxels * ell),
                                 (cfg.jump_ratio or 0.0) * slope])
    covered = np.zeros((h, w), bool)
    cand = np.zeros((h, w), bool)
    final = np.zeros((h, w), bool)
    depth = np.zeros((h, w))
    for i in range(n):
        S = occ[..., i]
        P = np.pad(S, 1)
        touch = P[:-2, 1:-1] | P[2:, 1:-1] | P[1:-1, :-2] | P[1:-1, 2:]
        fin = cand & ~touch
        fin |= cand & touch & S & (t[i] - depth > gap)  # met far in front of its own surface: kept
        final |= fin
        cand &= ~fin
        cand &= ~S  # covered while still touching: on the surface, dropped
        boundary = touch & ~S & ~covered & ~final & ~cand
        depth[boundary] = t[i]
        cand |= boundary
        covered |= S
    final |= cand
    return final, np.where(final, depth, 0.0)


@pytest.mark.parametrize("mode", ["opacity", "sigma"])
def test_matches_slice_by_slice_sweep(mode):
    # two blobs, one in front of the other: occluding contours inside the outline
    def sdf(x):
        a = np.linalg.norm(x - np.array([0.2, 0.15, 0.5]), axis=-1) - 0.3
        b = np.linalg.norm(x - np.array([-0.15, -0.1, -0.4]), axis=-1) - 0.5
        return np.minimum(a, b)

    f = field_from_sdf(sdf, res=32, sigma_max=80.0, shell=0.04)
    cam = Camera(look_at((0.5, 0.4, 4.3)), 40, 40, FOV)
    cfg = ScanConfig(mode=mode, sigma_min=20.0, step=0.03)
    r = scan(f, cam, config=cfg)
    ref, ref_depth = _reference_sweep(f, cam, r, cfg)
    assert r.silhouette.sum() > 40
    assert (r.silhouette ^ ref).sum() <= 2
    both = r.silhouette & ref
    np.testing.assert_allclose(r.depth[both], ref_depth[both], atol=1e-4)
    # the front blob's contour over the back blob is found (silhouette pixels inside the coverage)
    inner = r.silhouette & (r.surface_depth > 0)
    assert inner.sum() >= 10
    assert np.all(r.depth[inner] < r.surface_depth[inner] - 0.1)


@pytest.mark.parametrize("mode", ["opacity", "sigma"])
def test_skipping_work_keeps_the_result(sphere_field, cam, mode):
    fast = scan(sphere_field, cam, mode=mode, sigma_min=100.0)
    full = scan(sphere_field, cam, mode=mode, sigma_min=100.0, skip_empty=False)
    # the same shells are sampled, so skipping changes nothing but the work
    assert np.array_equal(fast.silhouette, full.silhouette)
    np.testing.assert_allclose(fast.depth, full.depth, atol=1e-5)
    assert full.lookups == full.n_slices * cam.width * cam.height
    assert fast.lookups < 0.3 * full.lookups


def test_non_square_image(sphere_field):
    wide = Camera(look_at((0.2, -0.3, 4.4)), 64, 40, FOV)  # same focal length as the 64² view
    for mode, kw in (("opacity", {}), ("sigma", {"sigma_min": 100.0})):
        assert_on_circle(wide, scan(sphere_field, wide, mode=mode, **kw).silhouette)


def test_sensor_and_camera_agree(sphere_field, cam):
    a = scan(sphere_field, cam)
    b = scan(sphere_field, cam.sensor())
    assert (a.silhouette ^ b.silhouette).sum() <= 2
    assert a.silhouette.sum() > 40


def test_empty_field(cam):
    f = Field((-1, -1, -1), (1, 1, 1), np.zeros((8, 8, 8), np.float32))
    for mode in ("opacity", "sigma"):
        r = scan(f, cam, mode=mode)
        assert not r.silhouette.any() and not r.occupied.any()
        assert r.lookups == 0 and r.n_slices == 0
        assert np.all(r.depth == 0)


def test_fully_opaque_field_outlines_the_box():
    f = Field((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5), np.full((8, 8, 8), 1e3, np.float32))
    cam = Camera(look_at((0.0, 0.0, 4.0)), 32, 32, FOV)
    for mode in ("opacity", "sigma"):
        r = scan(f, cam, mode=mode, step=0.004)  # finer than the shortest chord of an edge pixel
        o, d = cam.rays()
        from npr_mi.edges.scan import _slab

        tn, tf = _slab(o.reshape(-1, 3), d.reshape(-1, 3), f.bbox_min, f.bbox_max)
        box = (tf > tn).reshape(32, 32)
        # coverage is the box's projection, silhouettes the ring just outside it
        assert (r.occupied ^ box).sum() <= 4
        P = np.pad(box, 1)
        ring = ~box & (P[:-2, 1:-1] | P[2:, 1:-1] | P[1:-1, :-2] | P[1:-1, 2:])
        assert (r.silhouette ^ ring).sum() <= 4
        assert np.all(np.isfinite(r.depth))
        assert np.all(np.abs(r.depth[r.silhouette] - 3.5) < 0.1)  # the front face, 3.5 away


def test_huge_density_is_finite(cam):
    # σ = 1e8 inside, 0 outside (a binary voxelisation: the outline is a voxel staircase)
    f = Field((-1, -1, -1), (1, 1, 1), np.zeros((64, 64, 64), np.float32))
    f.sigma = np.where(sphere_sdf(radius=R)(f.voxel_centers()) < 0, 1e8, 0.0).astype(np.float32)
    f.invalidate()
    disc = np.pi * (cam.focal * np.tan(np.arcsin(R / np.linalg.norm(cam.origin)))) ** 2
    for mode, kw in (("opacity", {}), ("sigma", {"sigma_min": 1e4})):
        r = scan(f, cam, mode=mode, **kw)
        assert np.all(np.isfinite(r.depth)) and np.all(np.isfinite(r.surface_depth))
        assert r.silhouette.sum() > 40
        assert abs(r.occupied.sum() - disc) < 0.25 * disc
        err, _ = circle_error_px(cam, r.silhouette)
        assert np.median(np.abs(err)) < 1.5


def test_threshold_extremes(sphere_field, cam):
    never = scan(sphere_field, cam, A_min=1.0)
    assert not never.silhouette.any() and not never.occupied.any()
    assert np.all(np.isfinite(never.depth))
    first = scan(sphere_field, cam, A_min=0.0)
    base = scan(sphere_field, cam)
    assert first.silhouette.any() and np.all(np.isfinite(first.depth))
    assert first.occupied.sum() >= base.occupied.sum()
    keep = scan(sphere_field, cam, alpha_min=0.0)
    assert np.all(np.isfinite(keep.depth))
    assert_on_circle(cam, keep.silhouette)
    literal = scan(sphere_field, cam, alpha_length="step")
    assert_on_circle(cam, literal.silhouette)


def _kernel_names(hist):
    import re

    names = []
    for k in hist:
        ir = k["ir"].getvalue() if hasattr(k["ir"], "getvalue") else str(k["ir"])
        names.append(re.search(r"@(drjit_[0-9a-f]+)", ir).group(1))
    return names


def test_no_recompile_per_view(sphere_field):
    # other views, steps and thresholds must run the very same kernels (opaque parameters)
    cams = [Camera(look_at((4.4 * np.sin(a), 0.5, 4.4 * np.cos(a))), 32, 32, FOV) for a in (0.1, 0.9, 1.7)]
    old = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        runs = []
        for c, st, am in zip(cams, (0.02, 0.011, 0.031), (0.1, 0.2, 0.05)):
            dr.kernel_history()  # reading clears it
            scan(sphere_field, c, step=st, alpha_min=am)
            runs.append(_kernel_names(dr.kernel_history((dr.KernelType.JIT,))))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, old)
    assert len(runs[0]) >= 2
    assert runs[0] == runs[1] == runs[2]


def test_bad_arguments(sphere_field, cam):
    with pytest.raises(ValueError, match="mode"):
        scan(sphere_field, cam, mode="depth")
    with pytest.raises(ValueError, match="A_min"):
        scan(sphere_field, cam, A_min=1.5)
    with pytest.raises(ValueError, match="alpha_min"):
        scan(sphere_field, cam, alpha_min=-0.1)
    with pytest.raises(ValueError, match="step"):
        scan(sphere_field, cam, step=0.0)
    with pytest.raises(ValueError, match="n_slices"):
        scan(sphere_field, cam, n_slices=0)
    for bad in (dict(jump=0.0), dict(jump=float("nan")), dict(jump_ratio=-1.0), dict(jump_voxels=float("inf"))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            scan(sphere_field, cam, config=ScanConfig(**bad))
    with pytest.raises(ValueError, match="camera_or_sensor"):
        scan(sphere_field, "front")


def test_keywords_left_out_take_the_scan_config_defaults(sphere_field, cam):
    small = cam.with_resolution(16, 16)
    from npr_mi.edges.scan import resolve_config

    r = scan(sphere_field, small)
    # the defaults are ScanConfig's, written once (densities resolved for the field's box)
    assert r.config == resolve_config(ScanConfig(), sphere_field).to_dict()
    r2 = scan(sphere_field, small, A_min=0.3, step=0.05)
    assert r2.config == resolve_config(ScanConfig(A_min=0.3, step=0.05), sphere_field).to_dict()
    cfg = ScanConfig(mode="sigma", sigma_min=100.0)
    np.testing.assert_array_equal(scan(sphere_field, small, config=cfg).silhouette,
                                  scan(sphere_field, small, mode="sigma", sigma_min=100).silhouette)


def test_empty_blocks_hold_no_density_above_the_level(sphere_field):
    # a block the march jumps over must not contain a point whose trilinear σ reaches the level
    import mitsuba as mi

    from npr_mi.edges.scan import BLOCK_VOXELS, occupied_blocks

    thr = 50.0
    blocks = occupied_blocks(sphere_field, thr)
    assert 0 < blocks.sum() < blocks.size
    rng = np.random.default_rng(3)
    p = rng.uniform(sphere_field.bbox_min, sphere_field.bbox_max, (200000, 3))
    sig = np.asarray(sphere_field.eval_sigma(mi.Point3f(*(mi.Float(p[:, k].astype(np.float32)) for k in range(3)))))
    vox = sphere_field.voxel_size * BLOCK_VOXELS
    q = np.minimum(((p - sphere_field.bbox_min) / vox).astype(int), np.array(blocks.shape[::-1]) - 1)
    inside_empty = ~blocks[q[:, 2], q[:, 1], q[:, 0]]
    assert inside_empty.sum() > 1000 and (~inside_empty).sum() > 1000
    assert sig[inside_empty].max() < thr
    assert sig[~inside_empty].max() >= thr


def _box_sdf(c, h):
    c, h = np.asarray(c), np.asarray(h)

    def sdf(p):
        q = np.abs(p - c) - h
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
    return sdf


def _box_depth(camera, c, h):
    """Exact ray/box entry distance per pixel (inf where missed)."""
    o, d = camera.rays()
    lo, hi = np.asarray(c) - h, np.asarray(c) + h
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - o) / d, (hi - o) / d
    tn, tf = np.minimum(a, b).max(-1), np.maximum(a, b).min(-1)
    return np.where((tf >= tn) & (tn > 0), tn, np.inf)


def test_post_standing_on_a_plate_gives_its_contour_over_the_plate():
    # a post on a plate, seen from above and nearly along its side faces: rays just inside the
    # post's vertical silhouette edges run down along the faces into the plate, so the post
    # still covers the slice where the plate behind it begins (the case the depth-jump rule keeps)
    from scipy.ndimage import distance_transform_edt

    plate, post = ((0.0, -0.3, 0.0), (0.7, 0.1, 0.7)), ((0.1, 0.2, 0.1), (0.15, 0.4, 0.15))
    sp, sq = _box_sdf(*plate), _box_sdf(*post)
    f = field_from_sdf(lambda p: np.minimum(sp(p), sq(p)), res=96, sigma_max=200.0, shell=0.25 * 2.0 / 96)
    cam = Camera(look_at((0.15, 1.6, 3.6), target=(0.15, 0.0, 0.0)), 64, 64, np.radians(40.0))
    t_plate, t_post = _box_depth(cam, *plate), _box_depth(cam, *post)
    cover = np.isfinite(t_plate) | np.isfinite(t_post)
    inside = distance_transform_edt(cover) > 2.5  # away from the union's outline
    # the geometric contour: the post's two front vertical edges (both side faces face away)
    ys = np.linspace(-0.2, 0.6, 400)
    pts = np.concatenate([np.stack([np.full_like(ys, x), ys, np.full_like(ys, 0.25)], -1) for x in (-0.05, 0.25)])
    uv, _ = cam.project(pts)
    ij = np.floor(uv).astype(int)
    edge = np.zeros((64, 64), bool)
    edge[ij[:, 1], ij[:, 0]] = True
    edge &= inside
    assert edge.sum() >= 10
    # pixels within 1.5 px of the post's image outline (on its outer side)
    post_cov = np.isfinite(t_post)
    rim = ~post_cov & (distance_transform_edt(~post_cov) <= 1.0)
    near_rim = distance_transform_edt(~rim) <= 1.5

    def recall(sil):
        return (edge & (distance_transform_edt(~sil) <= 1.5)).sum() / edge.sum()

    plain = scan(f, cam, config=ScanConfig(jump=None))
    r = scan(f, cam)
    assert recall(plain.silhouette) <= 0.5  # the plain rule drops most of it
    assert recall(r.silhouette) >= 0.8
    # every silhouette point inside the outline lies on the post's contour, on the plate behind it
    inner = r.silhouette & inside
    assert inner.sum() >= 8 and np.all(near_rim[inner])
    assert np.all(r.depth[inner] < r.surface_depth[inner] - 0.1)
    # and the kernels agree with the slice-by-slice sweep of the same rule
    ref, ref_depth = _reference_sweep(f, cam, r, ScanConfig())
    assert (r.silhouette ^ ref).sum() <= 2
