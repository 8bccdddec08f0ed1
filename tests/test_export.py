"""Mesh export by marching cubes."""
import numpy as np
import pytest
import trimesh

from npr_mi.field import Field
from npr_mi.field.export import auto_level, export_mesh, field_mesh
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf

from helpers import chamfer_to_sphere


def test_sphere_field_exports_closed_outward_sphere(tmp_path):
    c, r = np.array([0.1, -0.05, 0.0]), 0.6
    f = field_from_sdf(sphere_sdf(c, r), res=40, albedo=(0.2, 0.5, 0.8))
    info = export_mesh(f, tmp_path / "s.ply")
    m = trimesh.load(tmp_path / "s.ply", process=False)
    assert info["faces"] == len(m.faces) > 1000
    assert m.is_watertight
    assert m.volume > 0  # outward orientation
    assert abs(m.volume / (4 / 3 * np.pi * r ** 3) - 1) < 0.02
    assert chamfer_to_sphere(m, c, r) < 0.01 * r
    # sRGB-encoded albedo as vertex colours
    np.testing.assert_allclose(m.visual.vertex_colors[:, :3].mean(0), [124, 188, 231], atol=2)


def test_auto_level_is_half_interior_density():
    f = field_from_sdf(sphere_sdf(), res=24, sigma_max=50.0)
    assert auto_level(f.sigma) == pytest.approx(25.0, rel=1e-3)


def test_box_touching_surface_is_closed():
    f = Field([-1] * 3, [1] * 3, np.full((8, 8, 8), 10.0, np.float32))
    v, faces, _, _ = field_mesh(f, level=5.0)
    m = trimesh.Trimesh(v, faces, process=True)
    assert m.is_watertight and m.volume > 0


def test_empty_field_and_bad_level_are_clear_errors(tmp_path):
    f = Field([-1] * 3, [1] * 3, np.zeros((8, 8, 8), np.float32))
    with pytest.raises(ValueError, match="level"):
        export_mesh(f, tmp_path / "e.ply")
    g = field_from_sdf(sphere_sdf(), res=16)
    with pytest.raises(ValueError, match="level"):
        export_mesh(g, tmp_path / "e.ply", level=1e9)
    with pytest.raises(ValueError, match="format"):
        export_mesh(g, tmp_path / "e.xyz")
    assert list(tmp_path.iterdir()) == []  # nothing half written
