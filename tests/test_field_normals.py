"""The crease-preserving normal filter (npr_mi.field.normals.bilateral_normals / filtered_normals)."""
import numpy as np
import pytest
from scipy import ndimage

from npr_mi.field.normals import bilateral_normals, filtered_normals, smoothed_normals

RES, HALF = 48, 0.55
H = 2.0 / RES


def _noisy_cube():
    """σ of a cube with a three-voxel ramp (as fits leave a surface) and blotchy noise on it."""
    ax = -1.0 + (np.arange(RES) + 0.5) * H
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    p = np.stack([x, y, z], -1)
    sdf = np.abs(p).max(-1) - HALF
    ramp = np.clip(-sdf / (3 * H) + 0.5, 0.0, 1.0)
    blot = ndimage.gaussian_filter(np.random.default_rng(1).normal(size=sdf.shape), 1.5)
    sigma = 40.0 * ramp * np.clip(1.0 + 0.25 * blot / blot.std(), 0.05, None)
    return sigma, p, sdf


def _errors(n, p, sdf):
    """Mean angle (degrees) to the nearest face's normal on the inner skin (0 < −sdf < 2 voxels),
    near the cube's edges (another face within 3 voxels, its own a voxel nearer) and on the faces' insides."""
    skin = (sdf < 0) & (sdf > -2 * H)
    a = np.abs(p)
    axis = a.argmax(-1)
    true = np.zeros_like(p)
    np.put_along_axis(true, axis[..., None], np.sign(np.take_along_axis(p, axis[..., None], -1)), -1)
    first, second = np.sort(a, -1)[..., 2], np.sort(a, -1)[..., 1]
    # near an edge (the other face within 3 voxels), but nearer its own face by a voxel or more
    edge = skin & (second > HALF - 3 * H) & (first - second > H)
    face = skin & (second < HALF - 5 * H)
    ang = np.degrees(np.arccos(np.clip(np.einsum("...i,...i", n, true), -1, 1)))
    return ang[edge].mean(), ang[face].mean()


def test_bilateral_normals_keep_creases_that_a_gaussian_of_the_same_reach_rounds():
    sigma, p, sdf = _noisy_cube()
    light = smoothed_normals(sigma, 1.0, 20.0)     # the filter's start: sharp but noisy
    wide = smoothed_normals(sigma, 2.5, 20.0)      # a Gaussian as wide as the filter's ball
    filt = filtered_normals(sigma, 1.0, 20.0, 2.5, 20.0, 8)
    e_light, f_light = _errors(light, p, sdf)
    e_wide, f_wide = _errors(wide, p, sdf)
    e_filt, f_filt = _errors(filt, p, sdf)
    # measured: edges 10.9° (light) / 27.1° (wide) / 4.4° (filtered); faces 5.5° / 2.7° / 1.6°
    assert e_filt < 0.3 * e_wide, (e_filt, e_wide)    # the wide Gaussian rounds the edges, the filter not
    assert e_filt < 0.6 * e_light, (e_filt, e_light)
    assert f_filt < 0.5 * f_light, (f_filt, f_light)  # and it takes the noise off the faces,
    assert f_filt < f_wide, (f_filt, f_wide)           # better than the wide Gaussian does
    assert np.isfinite(filt).all()
    nz = np.linalg.norm(filt, axis=-1)
    assert np.allclose(nz[nz > 0], 1.0, atol=1e-5)


def test_filtered_normals_filter_given_normals_over_the_occupancys_shell():
    """``normal=``: the passes run on the given normals (here σ's own, unsaturated), over the shell
    and with the weights of the saturated occupancy; given the occupancy's own normals, the
    result is the default's."""
    from npr_mi.field.normals import blurred_occupancy

    sigma, p, sdf = _noisy_cube()
    own = smoothed_normals(sigma, 1.0, 20.0, dtype=np.float32)
    assert np.array_equal(filtered_normals(sigma, 1.0, 20.0, 2.5, 20.0, 4, normal=own),
                          filtered_normals(sigma, 1.0, 20.0, 2.5, 20.0, 4))
    raw = smoothed_normals(sigma, 0.5, dtype=np.float32)
    got = filtered_normals(sigma, 1.0, 20.0, 2.5, 20.0, 4, normal=raw)
    G, g = blurred_occupancy(sigma, 1.0, 20.0, np.float32)
    shell = (G > 1e-3) & (G < 1.0 - 1e-3) & np.any(raw != 0.0, axis=-1)
    ref = bilateral_normals(raw, np.linalg.norm(g, axis=-1), shell, 2.5, 20.0, 4)
    assert np.array_equal(got, ref)
    assert np.array_equal(got[~shell], raw[~shell]) and not np.array_equal(got[shell], raw[shell])
    assert np.array_equal(filtered_normals(sigma, 1.0, 20.0, 2.5, 20.0, 0, normal=raw), raw)
    with pytest.raises(ValueError, match="normal"):
        filtered_normals(sigma, 1.0, 20.0, 2.5, 20.0, 4, normal=raw[:-1])


def test_bilateral_normals_leave_inactive_and_undefined_points_alone():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(6, 7, 8, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[0] = 0.0                                   # undefined normals: never a neighbour's source
    act = rng.random((6, 7, 8)) < 0.5
    w = rng.random((6, 7, 8)).astype(np.float32)
    out = bilateral_normals(n, w, act, 1.5, 30.0, 2)
    assert np.array_equal(out[~act], n[~act])
    assert np.isfinite(out).all()
    assert not np.array_equal(out[act], n[act])
    # zero weight everywhere: nothing to average, every normal kept (no NaN)
    same = bilateral_normals(n, np.zeros_like(w), act, 1.5, 30.0, 3)
    assert np.array_equal(same, n)
    # a hostile weight field: NaN and inf weights are not finite normals' business
    w_bad = w.copy()
    w_bad[1, 1, 1], w_bad[2, 2, 2], w_bad[3, 3, 3] = np.nan, np.inf, -5.0
    assert np.isfinite(bilateral_normals(n, w_bad, act, 1.5, 30.0, 2)).all()
    assert np.array_equal(bilateral_normals(n, w, act, 1.5, 30.0, 0), n)


@pytest.mark.parametrize("kw, match", [
    (dict(sigma_s=0.0), "sigma_s"), (dict(sigma_r=0.0), "sigma_r"), (dict(sigma_r=180.0), "sigma_r"),
    (dict(iterations=-1), "iterations"), (dict(iterations=1.5), "iterations"), (dict(radius=0), "radius"),
])
def test_bilateral_normals_refuse_bad_arguments(kw, match):
    n = np.zeros((4, 4, 4, 3), np.float32)
    with pytest.raises(ValueError, match=match):
        bilateral_normals(n, np.ones((4, 4, 4)), np.ones((4, 4, 4), bool), **kw)
    with pytest.raises(ValueError, match="normal"):
        bilateral_normals(n[..., :2], np.ones((4, 4, 4)), np.ones((4, 4, 4), bool))
    with pytest.raises(ValueError, match="weight, active"):
        bilateral_normals(n, np.ones((4, 4, 3)), np.ones((4, 4, 4), bool))
