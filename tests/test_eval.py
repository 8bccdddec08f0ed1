"""`fit` to a file, `evaluate` and the `fit` / `eval` verbs on a tiny dataset written by the dataset writer."""
import json

import numpy as np
import pytest

from npr_mi.cli import main
from npr_mi.data import DatasetConfig
from npr_mi.demo import DEMO_RADIUS
from npr_mi.eval import evaluate
from npr_mi.fit import fit, fit_data
from npr_mi.fit.checkpoint import checkpoint_path
from npr_mi.fit.config import preset
from npr_mi.field.io import load_field

from helpers import sphere_dataset


REPORT_KEYS = {"psnr", "psnr_fg", "albedo_psnr", "normal_mae_deg", "depth_rel_err", "mask_iou",
               "render_ms_per_frame", "fit_seconds", "settings"}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalds")
    # at the demo's framing, where the values below were measured (relative depth error scales
    # with the inverse camera distance)
    ds = sphere_dataset(root, DatasetConfig(views=8, test_views=2, res=32, spp=8, radius=DEMO_RADIUS))
    cfg = preset("fast", resolutions=(16, 32), iterations=(30, 30), batch_rays=2048)
    out = root / "fit.npz"
    res = fit(ds, out, config=cfg)
    return ds, out, res


def test_fit_writes_a_field_file_and_drops_the_checkpoint(tiny):
    ds, out, res = tiny
    f = load_field(out)
    assert f.sigma.shape == (32, 32, 32) and f.albedo.shape == (32, 32, 32, 3)
    assert f.roughness is None  # the dataset says every material is diffuse
    assert f.normal is not None and f.occupancy is not None
    assert f.meta["fit_config"]["preset"] == "fast" and len(f.meta["fit_stats"]) == 2
    assert f.meta["dataset_hash"] == fit_data(ds).digest()
    assert not checkpoint_path(out).exists()


def test_evaluate_reports_accurate_geometry(tiny):
    ds, out, _ = tiny
    rep = evaluate(out, ds)
    assert REPORT_KEYS <= set(rep)
    assert rep["views"] == 2 and rep["resolution"] == [32, 32]
    # just past the measured values (seeds 0 and 1: IoU 0.976 / 0.967, 13.8 / 15.1°, 0.026, 26.42 /
    # 26.45 dB, albedo 23.28 / 23.46 dB; 2-thread runs differ in the third digit; drawing the rays
    # among those that can meet density costs this 60-step fit 0.6 dB of test PSNR, and gains the
    # full fits 0.1-0.7 dB).  The sphere's box has side 1.70, so its density settings are those of
    # the reference box times 1.25 (npr_mi.field.units).  Normals: 21.1 / 19.9° since the AOV
    # reads the normal grid where rays enter the surface (15.4° for seed 0 as the weighted mean
    # over the shell): this 60-step 32³ fit's grid, blurred by 0.375 voxels, is noisy there,
    # where the fast and default fits of the shipped scenes gain up to 1.8° (bricks loses 0.2°;
    # benchmarks/normal_opacity.py).
    assert rep["mask_iou"] > 0.96
    assert rep["normal_mae_deg"] < 22.5
    assert rep["depth_rel_err"] < 0.03
    assert rep["psnr"] > 26.2 and rep["albedo_psnr"] > 22.9
    assert rep["fit_seconds"] > 0 and rep["render_ms_per_frame"] > 0
    json.dumps(rep)  # serialisable as it is


def test_eval_verb_writes_json(tiny, tmp_path, capsys):
    ds, out, _ = tiny
    rep = tmp_path / "r" / "report.json"
    assert main(["--quiet", "eval", str(out), str(ds), "--json", str(rep), "--max-views", "1"]) == 0
    def strict(name):
        raise AssertionError(f"{rep} holds the non-JSON constant {name}")

    d = json.loads(rep.read_text(), parse_constant=strict)
    assert REPORT_KEYS <= set(d) and d["views"] == 1
    assert "mask_iou" in capsys.readouterr().out


def test_fit_and_eval_verbs_reject_bad_arguments(tiny, tmp_path, capsys):
    ds, out, _ = tiny
    assert main(["fit", str(tmp_path / "missing"), str(tmp_path / "o.npz")]) == 2
    assert "DATASET" in capsys.readouterr().err
    assert main(["fit", str(ds), str(tmp_path / "o.txt")]) == 2
    assert "OUT" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["fit", str(ds), str(tmp_path / "o.npz"), "--preset", "slow"])
    assert main(["eval", str(tmp_path / "nope.npz"), str(ds)]) == 2
    assert "FIT" in capsys.readouterr().err
    bad = tmp_path / "trunc.npz"
    bad.write_bytes(out.read_bytes()[:100])
    assert main(["eval", str(bad), str(ds)]) == 2
    assert not (tmp_path / "o.npz").exists()


def test_resume_with_mismatched_checkpoint_is_an_error(tiny, tmp_path):
    ds, _, _ = tiny
    cfg = preset("fast", resolutions=(8, 16), iterations=(2, 2), batch_rays=256)
    out = tmp_path / "f.npz"
    from npr_mi.fit import fit_field

    fit_field(fit_data(ds), cfg, seed=0, checkpoint=checkpoint_path(out), stop_after_stage=0)
    with pytest.raises(ValueError, match="another config"):
        fit(ds, out, config=cfg.replace(batch_rays=128), resume=True)
    res = fit(ds, out, config=cfg, resume=True)
    assert [s["stage"] for s in res.stats] == [0, 1] and out.exists()
    assert not checkpoint_path(out).exists()


def test_field_fit_plugin_renders_a_fit_file_with_mi_render(tiny):
    import mitsuba as mi

    from npr_mi.data import load_dataset
    from npr_mi.field.shading_model import ShadingModel, render_rgb

    ds, out, _ = tiny
    cam = load_dataset(ds, "test").cameras[0]
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "field_fit", "field": str(out)},
                          "sensor": cam.sensor_dict(spp=4, pixel_format="rgb")})
    img = np.array(mi.render(scene), np.float32)
    ref, alpha = render_rgb(ShadingModel.from_field(load_field(out)), cam)
    assert img.shape == ref.shape and np.all(np.isfinite(img))
    assert np.abs(img - ref).mean() < 0.02  # jittered samples vs midpoints: same picture
    np.testing.assert_allclose(img[[0, 0, -1, -1], [0, -1, 0, -1]], 1.0, atol=1e-6)  # white background
    assert np.abs(img[alpha < 0.01] - 1.0).mean() < 0.01  # (sub-pixel samples may graze the object)


def test_fit_verb_reads_no_ground_truth(tiny, tmp_path):
    """`npr-mi fit` loads the training views without their ground-truth layers: a dataset whose
    training ground truth is gone still fits, while `eval` on that split names the missing file."""
    import shutil

    ds, _, _ = tiny
    copy = tmp_path / "ds"
    shutil.copytree(ds, copy)
    frames = json.loads((copy / "transforms_train.json").read_text())["frames"]
    gone = [copy / fr["gt"] for fr in frames if "gt" in fr]
    assert gone
    for p in gone:
        p.unlink()
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"resolutions": [8], "iterations": [2], "batch_rays": 256, "refine_iterations": 0}))
    out = tmp_path / "f.npz"
    assert main(["--quiet", "fit", str(copy), str(out), "--preset", "fast", "--config", str(cfg)]) == 0
    assert load_field(out).sigma.shape == (8, 8, 8)
    assert main(["--quiet", "eval", str(out), str(copy), "--split", "train"]) == 2
