"""The procedural multi-part scenes (scenes/assemblies.py) and the interior-contour metric."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from npr_mi.metrics.contours import contour_scores, mask_outline, split_contours

SCENES = Path(__file__).resolve().parents[1] / "scenes"


@pytest.fixture(scope="module")
def asm():
    spec = importlib.util.spec_from_file_location("scenes_assemblies", SCENES / "assemblies.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _closed_and_outward(v, f):
    # every directed edge appears once and its reverse once: a closed, consistently wound surface
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fwd = {tuple(x) for x in e}
    assert len(fwd) == len(e), "an edge is used twice in the same direction"
    assert all((b, a) in fwd for a, b in fwd), "an open edge"
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)  # signed volume


@pytest.mark.parametrize("name", ["bricks", "truss"])
def test_meshes_are_closed_outward_and_normalised(asm, name):
    meshes, scale, _ = asm.build(name)
    assert len(meshes) >= 3 and scale > 0
    for m, (v, f) in meshes.items():
        assert _closed_and_outward(v, f) > 0, m
        assert m in asm.COLOURS
    allv = np.concatenate([v for v, _ in meshes.values()])
    lo, hi = allv.min(0), allv.max(0)
    assert np.max(hi - lo) == pytest.approx(2.0) and np.allclose(lo + hi, 0.0, atol=1e-9)
    # the files on disk are what build() makes (python scenes/generate.py is deterministic)
    xml = (SCENES / f"{name}.xml").read_text()
    for m in meshes:
        assert f"assemblies/{name}_{m}.obj" in xml
        text = (SCENES / "assemblies" / f"{name}_{m}.obj").read_text().splitlines()
        vv = np.array([[float(x) for x in ln.split()[1:]] for ln in text if ln.startswith("v ")])
        np.testing.assert_allclose(vv, meshes[m][0], atol=2e-6)


def test_brick_gaps_are_the_stated_fine_voxels(asm):
    meshes, _, _ = asm.build("bricks")
    fine = asm.FINE

    def body(m):  # the brick's box: its first 8 vertices
        return meshes[m][0][:8]

    red, blue, yellow = body("red"), body("blue"), body("yellow")
    assert (blue[:, 0].min() - red[:, 0].max()) / fine == pytest.approx(asm.GAPS["bricks"]["red-blue"], rel=1e-6)
    assert (yellow[:, 2].min() - red[:, 2].max()) / fine == pytest.approx(asm.GAPS["bricks"]["red-yellow"],
                                                                          rel=1e-6)
    rods = meshes["rods"][0]
    n = len(rods) // 2
    r0, r1 = rods[:n], rods[n:]
    gap = r1[:, 2].min() - r0[:, 2].max()
    assert gap / fine == pytest.approx(asm.GAPS["bricks"]["rod-rod"], rel=1e-2)
    assert 2.5 < (r0[:, 2].max() - r0[:, 2].min()) / fine < 3.5  # rods about 3 fine voxels thick
    # the truss deck: plank gaps cycle through 1, 2, 3 fine voxels
    deck = asm.build("truss")[0]["deck"][0].reshape(-1, 8, 3)
    xs = sorted((p[:, 0].min(), p[:, 0].max()) for p in deck)
    gaps = [(b[0] - a[1]) / fine for a, b in zip(xs, xs[1:])]
    np.testing.assert_allclose(gaps[:3], asm.GAPS["truss"]["planks"], rtol=2e-2)


def test_bricks_dataset_has_interior_contours_and_every_material(tmp_path):
    from npr_mi.data import DatasetConfig, load_dataset, make_dataset

    cfg = DatasetConfig(views=1, test_views=1, res=96, spp=4)
    ds = load_dataset(make_dataset(SCENES / "bricks.xml", tmp_path / "bricks", cfg), "train")
    g = ds.gt[0]
    mask, sil = g["mask"] > 0.5, g["silhouette"]
    s = contour_scores(sil, sil, mask)
    # a multi-part model: many contours lie inside the outline (measured 145 against 323 on the
    # outline at 96²; a single convex part has none)
    assert s["interior"]["n_gt"] > 0.25 * s["outline"]["n_gt"] > 0
    assert s["all"]["f"] == 1.0 and not s["interior"]["empty"]
    colours = np.unique(np.round(g["albedo"][mask], 2), axis=0)
    assert len(colours) >= 5  # plate, bricks, posts, axle...


def _discs(n=64):
    yy, xx = np.mgrid[:n, :n] + 0.5
    back = (xx - 26) ** 2 + (yy - 32) ** 2 < 18 ** 2
    front = (xx - 40) ** 2 + (yy - 32) ** 2 < 14 ** 2
    mask = back | front
    # ground-truth occluding contours: the outline of the union plus the front disc's arc over the back one
    arc = mask_outline(front) & front & back
    return mask, (mask_outline(mask) & mask) | arc, arc


def test_contour_scores_separate_the_outline_from_interior_contours():
    mask, gt, arc = _discs()
    outline_only = mask_outline(mask) & mask
    s = contour_scores(outline_only, gt, mask)
    # (the arc's ends meet the outline: the few arc pixels in the band count as outline there)
    assert s["outline"]["recall"] > 0.95 and s["outline"]["precision"] == 1.0
    assert s["interior"]["recall"] == 0.0 and s["interior"]["n_gt"] > 20
    assert s["all"]["recall"] < 0.85  # the pooled score hides how much is missing inside
    perfect = contour_scores(gt, gt, mask)
    assert all(perfect[k]["f"] == 1.0 for k in ("all", "outline", "interior"))
    # an interior line shifted by one pixel still matches (same 1.5 px tolerance as line_prf)
    shifted = outline_only | np.roll(arc, 1, axis=1)
    assert contour_scores(shifted, gt, mask)["interior"]["recall"] > 0.9
    # a convex object has no interior contour: the empty class says so
    one = np.zeros((64, 64), bool)
    one[20:40, 20:40] = True
    ring = mask_outline(one) & one
    e = contour_scores(ring, ring, one)
    assert e["interior"]["empty"] and e["interior"]["n_gt"] == 0 and not e["outline"]["empty"]
    o, i = split_contours(gt, mask)
    assert not (o & i).any() and ((o | i) == gt).all()
    with pytest.raises(ValueError, match="shape"):
        contour_scores(gt[:10], gt, mask)
