"""Compositing line layers, and the per-view line pipeline."""
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.edges import lines_for_view
from npr_mi.edges.compose import compose_gooch, compose_lines, compose_toon, over
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf
from npr_mi.shading.field import analytic_sphere_aovs


def test_over_blends_by_intensity_and_opacity():
    img = np.full((4, 4, 3), 0.5, np.float32)
    I = np.zeros((4, 4), np.float32)
    I[1, 1], I[2, 2] = 1.0, 0.5
    out = over(img, I, color=(1.0, 0.0, 0.0), opacity=0.5)
    np.testing.assert_allclose(out[1, 1], [0.75, 0.25, 0.25])
    np.testing.assert_allclose(out[2, 2], [0.625, 0.375, 0.375])
    np.testing.assert_allclose(out[0, 0], 0.5)
    np.testing.assert_allclose(over(img, I, opacity=0.0), img)
    rgba = np.concatenate([img, np.zeros((4, 4, 1), np.float32)], -1)
    assert over(rgba, I)[1, 1, 3] == 1.0 and over(rgba, I)[0, 0, 3] == 0.0
    with pytest.raises(ValueError, match="opacity"):
        over(img, I, opacity=2.0)
    with pytest.raises(ValueError, match="intensity"):
        over(img, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="color"):
        over(img, I, color=(1.0, 0.0))


def test_style_presets():
    img = np.full((3, 3, 3), 0.5, np.float32)
    sil = np.zeros((3, 3), np.float32)
    cr = np.zeros((3, 3), np.float32)
    sil[0, 0] = 1.0
    cr[1, 1] = 1.0
    g = compose_gooch(img, sil, cr)
    assert g[0, 0].max() < 0.1                       # dark silhouettes
    assert g[1, 1].min() > 0.85                      # light creases
    np.testing.assert_allclose(g[2, 2], 0.5)
    # silhouettes drawn over creases where both are present
    both = compose_gooch(img, sil, sil)
    assert both[0, 0].max() < 0.1
    t = compose_toon(img, sil, cr)
    np.testing.assert_allclose(t[0, 0], 0.0)
    np.testing.assert_allclose(t[1, 1], 0.0)
    ln = compose_lines(sil, cr)
    np.testing.assert_allclose(ln[2, 2], 1.0)       # white paper
    np.testing.assert_allclose(ln[0, 0], 0.0)
    assert 0.0 < ln[1, 1, 0] < 1.0
    # custom colour and opacity
    c = compose_toon(img, sil, None, color=(0.0, 0.0, 1.0), opacity=1.0)
    np.testing.assert_allclose(c[0, 0], [0, 0, 1])
    with pytest.raises(ValueError, match="shape"):
        compose_lines()


def test_lines_for_view_scan_and_image_detectors():
    f = field_from_sdf(sphere_sdf(radius=0.6), res=64, sigma_max=200.0, shell=0.008)
    cam = Camera(look_at((0.0, 0.5, 4.4)), 48, 48, np.radians(45))
    out = lines_for_view(f, cam, edges="scan-opacity", line_weight=(1.0, 1.0))
    sil = out["silhouette_lines"]
    assert sil.sum() > 30 and out["crease"] is None
    np.testing.assert_allclose(out["silhouette"][sil], 1.0)
    assert out["d_range"][0] < out["d_range"][1]
    aovs = analytic_sphere_aovs(cam, radius=0.6)
    out2 = lines_for_view(None, cam, edges="sobel", creases="sobel", line_weight=(2.0, 1.0), aovs=aovs)
    assert out2["silhouette"].max() == 1.0
    assert not (out2["crease_lines"] & out2["silhouette_lines"]).any()
    assert out2["crease"].shape == (48, 48)
    # the image detector's outline and the scan's lie within a pixel or two of each other
    from scipy import ndimage
    dt = ndimage.distance_transform_edt(~out2["silhouette_lines"])
    assert np.median(dt[sil]) <= 1.5
    with pytest.raises(ValueError, match="edges"):
        lines_for_view(f, cam, edges="hed")
    with pytest.raises(ValueError, match="line_weight"):
        lines_for_view(f, cam, line_weight="thick")
    with pytest.raises(ValueError, match="aovs"):
        lines_for_view(None, cam, edges="canny")
