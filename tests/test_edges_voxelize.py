"""Mesh voxelisation into density fields (the detectors' test fields)."""
import mitsuba as mi
import numpy as np
import pytest
from pathlib import Path

from npr_mi.field.voxelize import field_from_mesh, normalizing_transform

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _cube(scale=0.5, angle=0.0):
    t = mi.ScalarTransform4f().rotate([0, 1, 0], angle) @ mi.ScalarTransform4f().scale(scale)
    return mi.load_dict({"type": "cube", "to_world": t})


def test_cube_inside_and_signed_distance():
    f = field_from_mesh(_cube(0.5, 30.0), bbox_min=(-1, -1, -1), bbox_max=(1, 1, 1), res=24,
                        sigma_max=100.0, shell=0.02)
    x = f.voxel_centers()
    # exact signed distance of the rotated cube (half size 0.5)
    a = np.radians(30.0)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    q = np.abs(x @ rot) - 0.5  # into the cube's frame (inverse rotation)
    sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    inside = f.sigma > 50.0
    assert np.mean(inside == (sdf < 0)) > 0.995
    # near the faces the shell follows the true distance: σ = σ_max·sigmoid(−s/shell)
    near = (np.abs(sdf) < 0.03) & (np.abs(q).min(-1) < 0.03) & (np.sort(np.abs(q), -1)[..., 1] > 0.1)
    s_est = -0.02 * np.log(100.0 / np.clip(f.sigma[near], 1e-6, 100 - 1e-4) - 1.0)
    assert near.sum() > 50
    np.testing.assert_allclose(s_est, -sdf[near], atol=2e-3)
    assert f.meta["kind"] == "mesh_voxelized"


def test_sphere_mesh_normalised_volume():
    f = field_from_mesh(SCENES / "sphere.obj", res=32, sigma_max=100.0)  # shipped (scenes/generate.py)
    vol = (f.sigma > 50).sum() * np.prod(f.voxel_size)
    assert vol == pytest.approx(4 / 3 * np.pi, rel=0.06)  # unit sphere, longest side 2
    # normalised into [-1, 1]^3: nothing dense outside it
    x = f.voxel_centers()
    assert not (f.sigma[np.abs(x).max(-1) > 1.0 + f.voxel_size[0]] > 50).any()
    assert (f.sigma > 50).any()


def test_normalizing_transform_and_errors(tmp_path):
    m = _cube(3.0)
    t = normalizing_transform(m)
    p = t @ mi.ScalarPoint3f(3.0, 3.0, 3.0)
    assert np.allclose(np.array(p), [1.0, 1.0, 1.0])
    with pytest.raises(FileNotFoundError, match="mesh"):
        field_from_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "x.stl"
    bad.write_text("solid")
    with pytest.raises(ValueError, match="mesh"):
        field_from_mesh(bad)
    with pytest.raises(ValueError, match="res"):
        field_from_mesh(m, res=1)
