"""Metrics: known values, tolerances, empty inputs and flicker of moving cameras."""
import math

import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data import Camera, look_at, orbit_cameras
from npr_mi.data.gt_lines import mesh_lines
from npr_mi.metrics import (MAX_PSNR_DB, albedo_psnr, albedo_scale, depth_rel_err, flicker,
                            flicker_pairs, line_prf, mask_iou, normal_mae, psnr)

rng = np.random.default_rng(0)


# --- PSNR -----------------------------------------------------------------
def test_psnr_known_value_and_identical():
    gt = rng.uniform(0.2, 0.8, (16, 16, 3))
    assert psnr(gt + 0.1, gt) == pytest.approx(20.0, abs=1e-9)
    assert psnr(gt + 0.01, gt) == pytest.approx(40.0, abs=1e-9)
    assert psnr(gt * 255 + 25.5, gt * 255, data_range=255) == pytest.approx(20.0, abs=1e-9)
    assert psnr(gt, gt) == MAX_PSNR_DB and np.isfinite(psnr(gt, gt))
    assert psnr(gt, gt, max_db=60.0) == 60.0


def test_psnr_foreground_mask():
    gt = np.zeros((8, 8, 3))
    pred = gt.copy()
    mask = np.zeros((8, 8), bool)
    mask[2:6, 2:6] = True
    pred[mask] += 0.1                        # error only in the foreground
    pred[0, 0] = 0.5                         # and a background pixel way off
    assert psnr(pred, gt, mask) == pytest.approx(20.0)
    # full image: MSE = (16 * 0.1^2 + 0.5^2) / 64 pixels
    assert psnr(pred, gt) == pytest.approx(10 * math.log10(64 / (16 * 0.01 + 0.25)))
    assert psnr(pred, gt, mask.astype(np.float32)[..., None]) == pytest.approx(20.0)
    assert psnr(pred, gt, np.zeros((8, 8), bool)) == MAX_PSNR_DB


def test_psnr_validates():
    with pytest.raises(ValueError, match="pred"):
        psnr(np.zeros((4, 4)), np.zeros((4, 5)))
    with pytest.raises(ValueError, match="mask"):
        psnr(np.zeros((4, 4)), np.zeros((4, 4)), mask=np.ones((3, 3)))
    with pytest.raises(ValueError, match="gt"):
        psnr(np.zeros((4, 4)), np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="data_range"):
        psnr(np.zeros((4, 4)), np.zeros((4, 4)), data_range=0)


# --- albedo ---------------------------------------------------------------
def test_albedo_psnr_is_invariant_to_channel_scale():
    gt = rng.uniform(0.1, 0.6, (16, 16, 3))
    mask = np.zeros((16, 16), bool)
    mask[3:13, 2:14] = True
    scale = np.array([0.5, 1.7, 0.9])
    np.testing.assert_allclose(albedo_scale(gt * scale, gt, mask), 1 / scale)
    assert albedo_psnr(gt * scale, gt, mask) == MAX_PSNR_DB
    noisy = gt + rng.normal(0, 0.02, gt.shape)
    a = albedo_psnr(noisy, gt, mask)
    b = albedo_psnr(noisy * scale, gt, mask)
    assert a == pytest.approx(b, abs=1e-6)
    assert 25.0 < a < 40.0                   # 0.02 noise is ~34 dB
    # without the scaling the plain PSNR is far lower
    assert psnr(noisy * scale, gt, mask) < a - 10.0
    # the background does not enter the scale
    bad_bg = noisy * scale
    bad_bg[~mask] = 50.0
    assert albedo_psnr(bad_bg, gt, mask) == pytest.approx(a, abs=1e-6)


def test_albedo_scale_with_black_prediction():
    gt = np.full((4, 4, 3), 0.5)
    pred = np.zeros((4, 4, 3))
    mask = np.ones((4, 4), bool)
    np.testing.assert_array_equal(albedo_scale(pred, gt, mask), [1.0, 1.0, 1.0])
    assert albedo_psnr(pred, gt, mask) == pytest.approx(20 * math.log10(1 / 0.5))


# --- normals ---------------------------------------------------------------
def test_normal_mae_known_angles():
    gt = np.zeros((2, 2, 3))
    gt[..., 2] = 3.0                                            # non-unit
    pred = np.zeros((2, 2, 3))
    pred[0, 0] = [1, 0, 0]                                      # 90
    pred[0, 1] = [0, 0, 0.2]                                    # 0
    pred[1, 0] = [0, 0, -5]                                     # 180
    pred[1, 1] = [1, 0, 1]                                      # 45
    assert normal_mae(pred, gt) == pytest.approx((90 + 0 + 180 + 45) / 4)
    # a zero prediction counts as 90 degrees; zero gt pixels are background
    pred[1, 0] = 0.0
    gt[0, 0] = 0.0
    assert normal_mae(pred, gt) == pytest.approx((0 + 90 + 45) / 3)
    # a mask restricts further; an empty foreground is 0
    m = np.zeros((2, 2), bool)
    m[1, 1] = True
    assert normal_mae(pred, gt, m) == pytest.approx(45.0)
    assert normal_mae(pred, np.zeros((2, 2, 3))) == 0.0


def test_normal_mae_tiny_angle_is_accurate():
    gt = np.zeros((1, 1, 3))
    gt[..., 2] = 1.0
    a = math.radians(1e-4)
    pred = np.array([[[math.sin(a), 0, math.cos(a)]]])
    assert normal_mae(pred, gt) == pytest.approx(1e-4, rel=1e-3)   # arccos would lose it


# --- depth / mask ------------------------------------------------------------
def test_depth_rel_err_median():
    gt = np.full((4, 4), 2.0)
    pred = gt.copy()
    pred[:2] *= 1.1                         # half the pixels 10 % off
    pred[2, 0] = 2.2                        # one more: the median is 0.1
    assert depth_rel_err(pred, gt) == pytest.approx(0.1)
    gt[0] = np.inf                          # background rows are left out
    gt[1] = 0.0
    assert depth_rel_err(pred, gt) == pytest.approx(0.0)
    pred2 = np.full((4, 4), np.nan)         # no prediction at all
    assert depth_rel_err(pred2, np.full((4, 4), 2.0)) == np.inf
    assert depth_rel_err(pred, gt, np.zeros((4, 4), bool)) == 0.0


def test_mask_iou():
    a = np.zeros((10, 10))
    b = np.zeros((10, 10))
    a[:, :6] = 0.9
    b[:, 4:] = 1.0
    assert mask_iou(a, b) == pytest.approx(20 / 100)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((3, 3)), np.zeros((3, 3), bool)) == 1.0
    assert mask_iou(a, b, threshold=0.95) == 0.0
    with pytest.raises(ValueError, match="gt"):
        mask_iou(a, np.zeros((9, 10)))


# --- line P/R/F ------------------------------------------------------------------
def _ring(res=48, r=15.0):
    y, x = np.mgrid[:res, :res] + 0.5
    d = np.hypot(x - res / 2, y - res / 2)
    return np.abs(d - r) < 0.5


def test_line_prf_identity_and_shifts():
    g = _ring()
    assert line_prf(g, g) == (1.0, 1.0, 1.0)
    for dy, dx in ((1, 0), (0, -1), (1, 1)):
        assert line_prf(np.roll(g, (dy, dx), (0, 1)), g).f == pytest.approx(1.0)
    line = np.zeros((32, 32), bool)
    line[10, 4:28] = True
    assert line_prf(np.roll(line, 3, 0), line) == (0.0, 0.0, 0.0)
    assert line_prf(np.roll(line, 2, 0), line).f == 0.0             # 2 px > 1.5 px
    assert line_prf(np.roll(line, 2, 0), line, tol=2.0).f == 1.0


def test_line_prf_is_one_to_one():
    g = np.zeros((32, 32), bool)
    g[10, 4:28] = True                                  # 24 px
    thick = g | np.roll(g, 1, 0) | np.roll(g, -1, 0)    # 72 px, all within 1 px of g
    p, r, f = line_prf(thick, g)
    assert r == 1.0
    assert p == pytest.approx(24 / 72)                  # each gt pixel matches once
    assert f == pytest.approx(2 * p / (p + 1))
    half = g.copy()
    half[10, 16:] = False
    p, r, f = line_prf(half, g)
    assert (p, r) == (1.0, pytest.approx(0.5))


def test_line_prf_empty_maps():
    e = np.zeros((8, 8), bool)
    g = e.copy()
    g[4, 2:6] = True
    assert line_prf(e, e) == (1.0, 1.0, 1.0)
    assert line_prf(e, g) == (0.0, 0.0, 0.0)
    assert line_prf(g, e) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="tol"):
        line_prf(g, g, tol=-1)
    with pytest.raises(ValueError, match="pred"):
        line_prf(g[:4], g)


# --- flicker --------------------------------------------------------------------
def test_static_line_has_zero_flicker():
    cam = Camera(look_at((0.0, 0.0, 4.0)), 32, 32, 0.8)
    line = np.zeros((32, 32), bool)
    line[16, 4:28] = True
    depth = np.full((32, 32), 4.0)
    assert flicker([line] * 5, [depth] * 5, [cam] * 5) == 0.0
    # a line that jumps by 4 px every frame flickers completely
    jumping = [np.roll(line, 4 * t, 0) for t in range(5)]
    assert flicker(jumping, [depth] * 5, [cam] * 5) == 1.0
    # no lines anywhere: nothing flickers; lines in one frame only: all of it does
    empty = np.zeros_like(line)
    assert flicker([empty, empty], [depth] * 2, [cam] * 2) == 0.0
    assert flicker([line, empty], [depth] * 2, [cam] * 2) == 1.0
    # ... unless the next frame's depth shows a surface in front of them: hidden, not flickering
    occluder = np.full((32, 32), 2.0)
    assert flicker([line, empty], [depth, occluder], [cam] * 2) == 0.0
    assert flicker([line, empty], [depth, occluder], [cam] * 2, occlusion_tol=None) == 1.0
    # zeros in a depth map mean "unknown", as in datasets that store line depth with 0 off-line
    line_depth = np.where(line, 4.0, 0.0)
    assert flicker([line, line], [line_depth] * 2, [cam] * 2) == 0.0
    assert flicker([line, empty], [line_depth, np.zeros((32, 32))], [cam] * 2) == 1.0


def test_flicker_of_geometric_lines_on_an_orbit_is_small():
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube"}})
    # azimuths 21, 32 and 44 degrees: the same three faces stay in view
    cams = orbit_cameras(32, 5.0, math.radians(45), 48, elevation_deg=25.0, start_deg=10.0)[1:4]
    outs = [mesh_lines(scene, c) for c in cams]
    lines = [o["silhouette"] | o["crease"] for o in outs]
    depths = [o["depth"] for o in outs]
    stable = flicker(lines, depths, cams)
    assert stable < 0.02
    # scrambling the depths breaks the reprojection: most pixels land off the lines
    wrong = [np.where(np.isfinite(d), d * 0.6, np.nan) for d in depths]
    assert flicker(lines, wrong, cams) > 0.5
    # a random scatter of pixels flickers heavily
    noise = [rng.random((48, 48)) < 0.02 for _ in cams]
    assert flicker(noise, [np.full((48, 48), 5.0)] * 3, cams) > 0.8
    assert flicker_pairs(lines, depths, cams, closed=True).shape == (3,)


def test_flicker_validates():
    cam = Camera(look_at((0.0, 0.0, 4.0)), 16, 16, 0.8)
    l = np.zeros((16, 16), bool)
    d = np.ones((16, 16))
    with pytest.raises(ValueError, match="lines"):
        flicker([l], [d], [cam])
    with pytest.raises(ValueError, match="depths"):
        flicker([l, l], [d], [cam, cam])
    with pytest.raises(ValueError, match="cameras"):
        flicker([l, l], [d, d], [cam, "x"])
    with pytest.raises(ValueError, match="lines"):
        flicker([l, l[:8]], [d, d], [cam, cam])
