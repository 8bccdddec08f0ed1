"""Mesh export of a *fitted* field: dataset of a sphere → fit → marching cubes → Chamfer to the true sphere."""
import numpy as np
import pytest
import trimesh

from npr_mi.cli import main
from npr_mi.data import DatasetConfig
from npr_mi.fit.config import preset
from npr_mi.field.export import export_mesh, field_mesh, is_fitted
from npr_mi.fit import fit
from npr_mi.field.io import load_field

from helpers import chamfer_to_sphere, sphere_dataset

CENTRE, RADIUS = np.zeros(3), 0.8


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = tmp_path_factory.mktemp("export_fitted")
    ds = sphere_dataset(root, DatasetConfig(views=16, test_views=1, res=64, spp=64), radius=RADIUS)
    # the smallest settings found to reach the target: a 64³ final grid, and less noise in the images
    # (64 spp) and in the steps (large batches, low σ rate, strong decay) than the fast preset
    cfg = preset("fast", resolutions=(32, 64), iterations=(40, 40), batch_rays=8192, lr_sigma=2.0,
                 lr_decay_per_stage=0.25)
    out = root / "fit.npz"
    fit(ds, out, config=cfg)
    return out


def _sphere_volume(r):
    return 4.0 / 3.0 * np.pi * r ** 3


#: Largest and mean distance of the exported vertices from the true sphere, in voxels of the final
#: grid (measured: 1.39 and 0.20).
VERTEX_MAX_VOX, VERTEX_MEAN_VOX = 1.6, 0.25


def test_fitted_sphere_mesh_lies_on_the_true_sphere(fitted, tmp_path):
    field = load_field(fitted)
    assert is_fitted(field)
    info = export_mesh(field, tmp_path / "ball.ply")
    m = trimesh.load(tmp_path / "ball.ply", process=False)
    assert info["faces"] == len(m.faces) > 1000
    assert m.is_watertight
    assert m.volume > 0  # faces oriented outwards
    # every vertex within a voxel or so of the sphere the images were rendered from
    vox = float(np.max(field.voxel_size))
    off = np.abs(np.linalg.norm(m.vertices - CENTRE, axis=1) - RADIUS) / vox
    assert off.max() < VERTEX_MAX_VOX and off.mean() < VERTEX_MEAN_VOX, (off.max(), off.mean())
    assert abs(m.volume / _sphere_volume(RADIUS) - 1) < 0.05
    assert chamfer_to_sphere(m, CENTRE, RADIUS) < 0.01 * RADIUS
    # the fitted σ does not saturate: an iso-level at half the density deep inside the sphere (read
    # from the grid here) carves the surface well inside, so the exported level must be far below it
    lo, hi = np.asarray(field.bbox_min), np.asarray(field.bbox_max)
    n_xyz = field.sigma.shape[::-1]  # grids are stored [z, y, x]
    x, y, z = (lo[a] + (np.arange(n_xyz[a]) + 0.5) * (hi[a] - lo[a]) / n_xyz[a] for a in range(3))
    zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")
    deep = np.sqrt(xx ** 2 + yy ** 2 + zz ** 2) < 0.5 * RADIUS
    half = 0.5 * float(np.median(field.sigma[deep]))
    assert info["level"] < 0.25 * half
    v, f, _, _ = field_mesh(field, half)
    assert chamfer_to_sphere(trimesh.Trimesh(v, f, process=False), CENTRE, RADIUS) > 0.02 * RADIUS


def test_export_mesh_verb_writes_the_same_mesh(fitted, tmp_path, capsys):
    ply = tmp_path / "cli" / "ball.ply"
    ply.parent.mkdir()
    assert main(["--quiet", "export-mesh", str(fitted), str(ply)]) == 0
    assert "wrote" in capsys.readouterr().out
    m = trimesh.load(ply, process=False)
    ref = export_mesh(load_field(fitted), tmp_path / "api.ply")
    assert len(m.vertices) == ref["vertices"] and len(m.faces) == ref["faces"]
    assert m.is_watertight and m.volume > 0
    assert chamfer_to_sphere(m, CENTRE, RADIUS) < 0.01 * RADIUS
    # an explicit level is honoured: a deep level gives a smaller mesh
    deep = tmp_path / "cli" / "deep.ply"
    assert main(["--quiet", "export-mesh", str(fitted), str(deep), "--level", "30"]) == 0
    assert 0 < trimesh.load(deep, process=False).volume < m.volume


def test_export_mesh_verb_rejects_bad_input(fitted, tmp_path, capsys):
    out = tmp_path / "o.ply"
    missing = tmp_path / "missing.npz"
    assert main(["--quiet", "export-mesh", str(missing), str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(missing) in err[0]
    for bad in ("abc", "-1", "1e9"):
        assert main(["--quiet", "export-mesh", str(fitted), str(out), "--level", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "level" in err[0], (bad, err)
    assert main(["--quiet", "export-mesh", str(fitted), str(tmp_path / "o.xyz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "o.xyz" in err[0]
    assert list(tmp_path.iterdir()) == []  # nothing half written
