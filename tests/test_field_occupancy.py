"""Occupancy grids: pooling, thresholds, dilation, and conservative skipping."""
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.field.grid import Field
from npr_mi.field.occupancy import build_occupancy, occupied_fraction, rays_meeting_cells
from npr_mi.field.march import camera_rays, march, render_aovs


def test_pooling_threshold_and_dilation():
    s = np.zeros((16, 16, 16), np.float32)
    s[5, 9, 2] = 1.0
    occ = build_occupancy(s, factor=4, threshold=0.5, dilate=0)
    assert occ.shape == (4, 4, 4) and occ.sum() == 1 and occ[1, 2, 0]
    assert build_occupancy(s, factor=4, threshold=2.0).sum() == 0
    # one-voxel dilation: a voxel at a cell border marks the neighbouring cell too
    assert build_occupancy(s, factor=4, threshold=0.5, dilate=1).sum() == 1
    s2 = np.zeros((16, 16, 16), np.float32)
    s2[4, 7, 8] = 1.0  # z at a cell's low face, y at a high face, x at a low face
    dil = build_occupancy(s2, factor=4, threshold=0.5, dilate=1)
    assert dil.sum() == 8 and dil[0:2, 1:3, 1:3].all()
    # uneven sizes: ceil(n / factor) cells per axis, every fine voxel counted
    odd = np.zeros((5, 7, 9), np.float32)
    odd[-1, -1, -1] = 1.0
    occ = build_occupancy(odd, factor=4, threshold=0.5, dilate=0)
    assert occ.shape == (2, 2, 3) and occ[-1, -1, -1] and occ.sum() == 1


def test_extreme_values_and_default_threshold():
    s = np.zeros((8, 8, 8), np.float32)
    s[0, 0, 0] = np.nan
    s[7, 7, 7] = np.inf
    s[0, 7, 0] = 1e-8
    diag = 2 * np.sqrt(3)
    occ = build_occupancy(s, factor=2, dilate=0, diagonal=diag)
    assert occ.sum() == 1 and occ[3, 3, 3]
    # default threshold: 0.01 / diagonal
    s2 = np.full((4, 4, 4), 0.009 / diag, np.float32)
    assert build_occupancy(s2, factor=2, diagonal=diag).sum() == 0
    assert build_occupancy(s2 * 1.2, factor=2, diagonal=diag).all()
    assert occupied_fraction(build_occupancy(s2 * 1.2, factor=2, diagonal=diag)) == 1.0
    with pytest.raises(ValueError, match="diagonal"):  # no box size is assumed
        build_occupancy(s2)


def test_argument_validation():
    s = np.zeros((4, 4, 4), np.float32)
    with pytest.raises(ValueError, match="factor"):
        build_occupancy(s, factor=0)
    with pytest.raises(ValueError, match="dilate"):
        build_occupancy(s, dilate=-1)
    with pytest.raises(ValueError, match="threshold"):
        build_occupancy(s, threshold=float("nan"))
    with pytest.raises(ValueError, match="sigma"):
        build_occupancy(np.zeros((4, 4)))


def test_skipping_is_conservative_on_scattered_density():
    """Small dense blobs in empty space: skipping reproduces the full march."""
    rng = np.random.default_rng(0)
    s = np.zeros((24, 24, 24), np.float32)
    for _ in range(12):
        z, y, x = rng.integers(0, 24, 3)
        s[max(z - 1, 0):z + 2, max(y - 1, 0):y + 2, max(x - 1, 0):x + 2] = rng.uniform(1, 40)
    f = Field((-1, -1, -1), (1, 1, 1), s, albedo=rng.random((24, 24, 24, 3)).astype(np.float32))
    f.update_occupancy(factor=4)
    assert occupied_fraction(f.occupancy) < 0.9
    cam = Camera(look_at((1.0, 2.5, 3.5)), 32, 32, np.radians(40))
    a = render_aovs(f, cam, normals="gradient", skip_empty=True)
    b = render_aovs(f, cam, normals="gradient", skip_empty=False)
    assert b["opacity"].max() > 0.5
    for k in a:
        assert np.allclose(a[k], b[k], atol=1e-5), k


def test_skipping_reduces_the_work_per_ray():
    from npr_mi.field.voxelize import field_from_sdf, sphere_sdf

    f = field_from_sdf(sphere_sdf(radius=0.4), res=32, sigma_max=500.0, profile="ramp")
    f.update_occupancy()
    o, d, _ = camera_rays(Camera(look_at((0.5, 1.0, 3.5)), 24, 24, np.radians(50)))
    full = march(f, o, d, "depth", skip_empty=False, count=True)
    skip = march(f, o, d, "depth", skip_empty=True, count=True)
    _, _, hit = f.ray_box(o, d)
    h = hit.numpy()
    it_full, it_skip = full["iterations"].numpy()[h], skip["iterations"].numpy()[h]
    assert it_skip.mean() < 0.5 * it_full.mean()
    assert np.all(skip["samples"].numpy() <= full["samples"].numpy())
    assert np.allclose(skip["weight"].numpy(), full["weight"].numpy(), atol=1e-5)
    assert np.allclose(skip["depth"].numpy(), full["depth"].numpy(), atol=1e-4)


@pytest.mark.parametrize("factor", [1, 3])
def test_rays_meeting_cells_never_miss_a_marked_cell_and_stay_near_them(factor):
    """Against a dense reference (about 40 samples per cell along each chord): every ray through a marked
    cell is reported, and no ray further than two coarse cells from every marked cell is."""
    rng = np.random.default_rng(3)
    lo, hi = np.array([-0.3, 0.1, -1.0]), np.array([0.9, 0.7, 1.4])  # box and grid not cubic
    cells = np.zeros((40, 12, 22), bool)
    for z, y, x in zip(*(rng.integers(0, n - 2, 4) for n in cells.shape)):
        cells[z:z + 2, y:y + 2, x:x + 2] = True
    n = 3000
    o = rng.uniform(lo - 2.0, hi + 2.0, (n, 3))
    target = rng.uniform(lo - 0.5, hi + 0.5, (n, 3))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = rays_meeting_cells(cells, lo, hi, o, d, factor=factor)
    # reference: sample each chord in the box densely (~40 samples per cell) and look the cells up
    from npr_mi.field.grid import ray_box_np

    size = (hi - lo) / np.array(cells.shape[::-1])
    t0, t1, hit = ray_box_np(lo, hi, o, d)
    t = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0.0, 1.0, 1500, dtype=np.float32)[None, :]
    pts = (o[:, None, :] + d[:, None, :] * t[..., None]).astype(np.float32)
    ijk = np.clip(((pts - lo) / size).astype(int), 0, np.array(cells.shape[::-1]) - 1)
    through = cells[ijk[..., 2], ijk[..., 1], ijk[..., 0]].any(axis=1) & hit
    assert through.sum() > 30 and np.all(got[through])  # conservative
    # rays far from every marked cell are not reported (the test can fail: it is not "all True")
    centres = lo + (np.argwhere(cells)[:, ::-1] + 0.5) * size
    rel = centres[None, :, :] - o[:, None, :]
    along = np.clip(np.sum(rel * d[:, None, :], -1), 0.0, None)
    dist = np.linalg.norm(rel - along[..., None] * d[:, None, :], axis=-1).min(axis=1)
    far = dist > (2.0 * factor + 1.0) * np.linalg.norm(size)
    assert far.sum() > 150 and not got[far].any()
    assert got.mean() < 0.8
    assert not rays_meeting_cells(np.zeros((4, 4, 4), bool), lo, hi, o, d).any()
    with pytest.raises(ValueError, match="cells"):
        rays_meeting_cells(np.zeros((4, 4), bool), lo, hi, o, d)
