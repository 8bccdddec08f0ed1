"""`npr-mi dataset` and `npr-mi demo`: a run end to end, and every kind of bad input.

Bad input ends with exit status 2, one line naming the file or argument, and nothing written.
"""
import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from npr_mi.cli import main
from npr_mi.data import load_dataset

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SMALL = ["--views", "2", "--test-views", "2", "--res", "32", "--spp", "4"]


def _fails(capsys, argv, *needles):
    rc = main(["--quiet", *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("npr-mi: error:"), err
    for n in needles:
        assert n in err, err
    return err


def test_dataset_verb_writes_a_loadable_dataset(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["--quiet", "dataset", str(SCENES / "fandisk.xml"), str(out), *SMALL, "--seed", "3"]) == 0
    assert "wrote" in capsys.readouterr().out
    ds = load_dataset(out, "test")
    assert ds.images.shape == (2, 32, 32, 4) and ds.meta["all_diffuse"] is True
    assert ds.meta["settings"]["seed"] == 3
    assert ds.gt_stack("crease").sum() > 0  # fandisk's sharp edges


def _nothing_written(parent: Path, out: Path):
    assert not out.exists()
    assert not [p for p in parent.iterdir() if p.name.startswith(".")]


def test_missing_scene(tmp_path, capsys):
    _fails(capsys, ["dataset", str(tmp_path / "nope.xml"), str(tmp_path / "out"), *SMALL], "nope.xml")
    _nothing_written(tmp_path, tmp_path / "out")


def test_scene_mitsuba_rejects(tmp_path, capsys):
    bad = tmp_path / "broken.xml"
    bad.write_text('<scene version="3.0.0"><shape type="obj"><string name="filename" value="no.obj"/></shape>')
    _fails(capsys, ["dataset", str(bad), str(tmp_path / "out"), *SMALL], "broken.xml")
    _nothing_written(tmp_path, tmp_path / "out")


def test_scene_without_a_mesh(tmp_path, capsys):
    empty = tmp_path / "lights_only.xml"
    empty.write_text('<scene version="3.0.0"><emitter type="constant"/></scene>')
    _fails(capsys, ["dataset", str(empty), str(tmp_path / "out"), *SMALL], "lights_only.xml", "no shape")
    _nothing_written(tmp_path, tmp_path / "out")


@pytest.mark.parametrize("opt", ["--views", "--test-views", "--spp", "--res"])
def test_zero_counts(tmp_path, capsys, opt):
    argv = ["dataset", str(SCENES / "spot.xml"), str(tmp_path / "out"), *SMALL, opt, "0"]
    _fails(capsys, argv, opt)
    _nothing_written(tmp_path, tmp_path / "out")


def test_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _fails(capsys, ["dataset", str(SCENES / "spot.xml"), str(blocker / "out"), *SMALL], "a_file/out")
    _fails(capsys, ["dataset", str(SCENES / "spot.xml"), str(blocker), *SMALL], "a_file", "not a directory")
    assert blocker.read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_non_empty_out_needs_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    _fails(capsys, ["dataset", str(SCENES / "spot.xml"), str(out), *SMALL], "--overwrite")
    assert (out / "notes.txt").read_text() == "keep"


TINY_FIT = ["--preset", "fast", "--iterations", "6,4"]


def test_demo_runs_end_to_end_and_reuses_by_content(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["--quiet", "demo", "--out", str(out), *SMALL, *TINY_FIT]
    assert main(argv) == 0
    sheet = iio.imread(out / "dataset_sheet.png")
    assert sheet.ndim == 3 and sheet.shape[0] > 300 and sheet.shape[1] > 900
    assert np.std(sheet[..., :3]) > 10  # not blank
    summary = iio.imread(out / "summary.png")
    assert summary.shape[1] > 1000 and np.std(summary[..., :3]) > 10
    report = json.loads((out / "eval.json").read_text())
    assert 0.0 <= report["mask_iou"] <= 1.0 and np.isfinite(report["psnr"])
    for style in ("blinn_phong", "gooch_lines", "toon_lines", "lines"):
        pngs = sorted((out / "render" / style).glob("*.png"))
        assert len(pngs) == 2, style  # the two test views
    assert (out / "orbit.mp4").stat().st_size > 0
    stamps = {p: p.stat().st_mtime_ns for p in (out / "dataset" / "meta.json", out / "fit.npz",
                                                 out / "summary.png")}
    capsys.readouterr()
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.count("reused") == 3, text  # dataset, fit, renders + summary
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items())
    # another seed: the dataset is rendered again and the field refitted
    assert main([*argv, "--seed", "1"]) == 0
    assert load_dataset(out / "dataset").meta["settings"]["seed"] == 1
    assert (out / "fit.npz").stat().st_mtime_ns != stamps[out / "fit.npz"]


def test_demo_iterations_must_match_the_preset_stages(tmp_path, capsys):
    _fails(capsys, ["demo", "--out", str(tmp_path / "d"), *SMALL, "--preset", "fast", "--iterations", "5"],
           "--iterations", "2 stages")
    assert not (tmp_path / "d").exists()


def test_demo_missing_scene(tmp_path, capsys):
    _fails(capsys, ["demo", "--out", str(tmp_path / "d"), "--scene", str(tmp_path / "x.xml"), *SMALL], "x.xml")
    assert not (tmp_path / "d").exists()


def test_demo_with_a_corrupt_dataset_names_the_file(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["--quiet", "demo", "--out", str(out), *SMALL, *TINY_FIT]) == 0
    (out / "dataset_sheet.png").unlink()
    tf = out / "dataset" / "transforms_test.json"
    tf.write_text(tf.read_text()[:-40])
    _fails(capsys, ["demo", "--out", str(out), *SMALL, *TINY_FIT], "transforms_test.json", "not valid JSON")
    assert not (out / "dataset_sheet.png").exists()
