"""`npr-mi batch` (npr_mi.batch): a 2 x 2 job of tiny real datasets, fits and renders on a local Ray,
reuse by content, failing units retried and reported, and the job file's schema errors."""
import json
import os
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from scipy import ndimage

from helpers import sphere_scene_xml
from npr_mi import cli
from npr_mi.batch import EXIT_FAILED, load_job
from npr_mi.batch.run import _check_reachable, _sheet_rows, start_ray, stop_ray
from npr_mi.batch.tasks import render_key
from npr_mi.data.dataset import DatasetConfig
from npr_mi.data.parsers import load_dataset
from npr_mi.pipeline import dataset_key, fit_key

pytestmark = pytest.mark.xdist_group("batch")  # one worker starts Ray once for the module

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(views=6, test_views=2, res=32, spp=4)
HEAD = """scenes = ["ball.xml", {{path = "box.xml", name = "cube"}}{extra}]

[job]
out = "out"

[dataset]
views = 6
test_views = 2
res = 32
spp = 4
gt_lines = false

[fit]
preset = "fast"
resolutions = [16]
iterations = [20]
batch_rays = 256
light_grid_res = 8
shadow_refresh = 0

[resources]
dataset = {{num_cpus = 2, memory_mb = 512}}
fit = {{num_cpus = 2, memory_mb = 512}}
render = {{num_cpus = 1, memory_mb = 256}}

[[styles]]
name = "gooch_lines"
style = "gooch"
params = {{preset = "paper"}}
edges = "scan-opacity"
"""
TOON = """
[[styles]]
name = "{name}"
style = "toon"
params = {{thresholds = [0.3], levels = [{level}, 1.0]}}
"""


def _scenes(d):
    """A sphere and a turned cube under the same lights (one kernel structure: cheap to compile)."""
    (d / "ball.xml").write_text(sphere_scene_xml(0.8))
    (d / "box.xml").write_text(sphere_scene_xml(0.8).replace(
        '<shape type="sphere"><float name="radius" value="0.8"/>',
        '<shape type="cube"><transform name="to_world"><rotate y="1" angle="30"/><scale value="0.6"/></transform>'))


def _session_processes(session_dir):
    """Process ids whose command line names the Ray session folder."""
    name = os.path.basename(session_dir)
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if name in cmd:
            found.append(int(pid))
    return found


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray (2 CPUs) for the module; shut down at the end, leaving no process of its session."""
    info = start_ray(num_cpus=2)
    assert info["owned"] and info["cpus"] == 2.0
    yield info
    info["owned"] = True
    stop_ray(info)
    deadline = time.time() + 20.0
    while _session_processes(info["session_dir"]) and time.time() < deadline:
        time.sleep(0.25)
    assert not _session_processes(info["session_dir"]), "Ray processes left after shutdown"


@pytest.fixture(scope="module")
def grid(ray_local, tmp_path_factory):
    """The 2 x 2 job (two sphere scenes x Gooch with scan lines, toon) run through `npr-mi batch`."""
    d = tmp_path_factory.mktemp("batch")
    _scenes(d)
    job = d / "grid.toml"
    job.write_text(HEAD.format(extra="") + TOON.format(name="toon", level=0.2))
    rc = cli.main(["--quiet", "batch", str(job)])
    report = json.loads((d / "out" / "batch.json").read_text())
    return d, job, rc, report


def _units(report, **match):
    return [u for u in report["units"] if all(u[k] == v for k, v in match.items())]


def test_grid_job_writes_every_output(grid):
    d, job, rc, report = grid
    out = d / "out"
    assert rc == 0 and report["exit_status"] == 0
    assert report["counts"] == {"ok": 8, "failed": 0, "skipped": 0, "reused": 0}
    assert [u["id"] for u in report["units"]] == [
        "ball/dataset", "ball/fit", "ball/gooch_lines", "ball/toon",
        "cube/dataset", "cube/fit", "cube/gooch_lines", "cube/toon"]
    import mitsuba as mi

    for u in report["units"]:
        assert u["status"] == "ok" and u["attempts"] == 1 and u["error"] is None
        assert u["seconds"] > 0 and u["cpu_seconds"] > 0 and all((out / p).exists() for p in u["outputs"])
        # the worker ran in the driver's variant with as many Dr.Jit threads as the unit's CPUs
        assert u["worker"]["variant"] == mi.variant()
        assert u["worker"]["threads"] == u["resources"]["num_cpus"]
    assert _units(report, id="ball/fit")[0]["needs"] == ["ball/dataset"]
    assert _units(report, id="ball/toon")[0]["needs"] == ["ball/fit"]

    for name, scene in (("ball", "ball.xml"), ("cube", "box.xml")):
        root = out / name
        # datasets and fits are the content-keyed stages of npr_mi.pipeline
        key = json.loads((root / "dataset.key.json").read_text())["key"]
        assert key == dataset_key(d / scene, DatasetConfig(**TINY), lines=False)
        fkey = json.loads((root / "fit.key.json").read_text())["key"]
        assert fkey == fit_key(root / "dataset", load_job(job).fit_config())
        test = load_dataset(root / "dataset", "test")
        pictures = {}
        for style, unit in (("gooch", "gooch_lines"), ("toon", "toon")):
            rec = json.loads((root / "render" / unit / "render.key.json").read_text())
            spec = next(s for s in load_job(job).renders if s.column == unit).to_dict()
            assert rec["key"] == render_key(fkey, spec) and rec["fit_key"] == fkey
            for i in range(2):
                img = iio.imread(root / "render" / unit / f"{style}_{i:03d}.png").astype(np.float32) / 255.0
                assert img.shape == (32, 32, 3) and img.std() > 0.05
                mask = test.gt[i]["mask"] > 0.5
                inside = ndimage.binary_erosion(mask, iterations=2)
                outside = ~ndimage.binary_dilation(mask, iterations=2)
                assert inside.sum() > 20 and outside.sum() > 200
                ink = np.abs(1.0 - img).max(axis=-1)  # distance from the white background
                assert np.mean(ink[inside] > 0.1) > 0.9, f"{name} {style} {i}: object missing inside the mask"
                assert np.mean(ink[outside] < 0.02) > 0.9, f"{name} {style} {i}: ink outside the mask"
                pictures[style, i] = img
        # the two styles are different pictures of the same object
        assert np.abs(pictures["gooch", 0] - pictures["toon", 0]).max() > 0.2
    sheet = iio.imread(out / "sheet.png")
    assert sheet.ndim == 3 and sheet.shape[0] > 200 and sheet[..., :3].std() > 10
    assert report["sheet"] == "sheet.png" and report["ray"]["address"] == "local"


def test_rerun_reuses_every_unit(grid):
    d, job, _, _ = grid
    pngs = sorted(p for n in ("ball", "cube") for c in ("gooch_lines", "toon")
                  for p in (d / "out" / n / "render" / c).glob("*.png"))
    stamps = [p.stat().st_mtime_ns for p in pngs]
    assert len(pngs) == 8
    assert cli.main(["--quiet", "batch", str(job)]) == 0
    report = json.loads((d / "out" / "batch.json").read_text())
    assert report["counts"] == {"ok": 8, "failed": 0, "skipped": 0, "reused": 8}
    assert [p.stat().st_mtime_ns for p in pngs] == stamps


def test_failed_units_are_retried_and_reported_the_others_finish(grid, capsys):
    d, _, _, _ = grid
    (d / "broken.xml").write_text("<scene version='3.0.0'><shape type='obj'>")
    # a foreign file where one render set goes: never overwritten, so that unit fails
    blocked = d / "out" / "cube" / "render" / "toon_dark"
    blocked.write_text("not mine")
    job = d / "failing.toml"
    job.write_text(HEAD.format(extra=', "broken.xml"') + TOON.format(name="toon_dark", level=0.05))
    rc = cli.main(["--quiet", "batch", str(job)])
    assert rc == EXIT_FAILED == 1
    report = json.loads((d / "out" / "batch.json").read_text())
    assert report["exit_status"] == 1
    by_id = {u["id"]: u for u in report["units"]}
    # the 2 x 2 grid: three render sets succeed, the blocked one failed after its retry
    for uid in ("ball/gooch_lines", "ball/toon_dark", "cube/gooch_lines"):
        assert by_id[uid]["status"] == "ok" and by_id[uid]["attempts"] == 1
    assert by_id["ball/gooch_lines"]["reused"] and not by_id["ball/toon_dark"]["reused"]
    bad = by_id["cube/toon_dark"]
    assert bad["status"] == "failed" and bad["attempts"] == 2 and len(bad["attempt_seconds"]) == 2
    assert str(blocked) in bad["error"] and "not replacing it" in bad["error"]
    assert blocked.read_text() == "not mine"
    # a broken scene: its dataset failed twice, what needs it was not run
    ds = by_id["broken/dataset"]
    assert ds["status"] == "failed" and ds["attempts"] == 2
    assert "broken.xml" in ds["error"] and "not a valid XML scene" in ds["error"]
    for uid in ("broken/fit", "broken/gooch_lines", "broken/toon_dark"):
        assert by_id[uid]["status"] == "skipped" and by_id[uid]["attempts"] == 0
        assert by_id[uid]["error"].startswith("not run: broken/")
    assert report["counts"] == {"ok": 7, "failed": 2, "skipped": 3, "reused": 6}
    err = capsys.readouterr().err
    assert "cube/toon_dark failed after 2 attempt(s)" in err and "broken/dataset failed" in err
    assert (d / "out" / "ball" / "render" / "toon_dark" / "toon_000.png").is_file()
    assert not list((d / "out").glob(".attempts*"))
    sheet = iio.imread(d / "out" / "sheet.png")
    assert sheet.shape[0] > 300  # three rows: ball, cube, broken


def test_a_dataset_folder_as_source_has_the_fit_key_of_its_content(grid):
    d, job, _, _ = grid
    text = HEAD.format(extra="").replace('scenes = ["ball.xml", {path = "box.xml", name = "cube"}]',
                                         'datasets = [{path = "out/ball/dataset", name = "ball"}]')
    given = d / "given.toml"
    given.write_text(text + TOON.format(name="toon", level=0.2))
    assert cli.main(["--quiet", "batch", str(given)]) == 0
    report = json.loads((d / "out" / "batch.json").read_text())
    # no dataset unit; the fit of the folder has the key of the scene's fit (same content,
    # same settings), so it and the render sets are reused
    assert [(u["id"], u["status"], u["needs"], u["reused"]) for u in report["units"]] == [
        ("ball/fit", "ok", [], True), ("ball/gooch_lines", "ok", ["ball/fit"], True),
        ("ball/toon", "ok", ["ball/fit"], True)]
    assert report["units"][0]["key"] == fit_key(d / "out" / "ball" / "dataset", load_job(job).fit_config())


def test_resources_beyond_the_cluster_are_refused(ray_local, tmp_path, capsys):
    _scenes(tmp_path)
    job = tmp_path / "j.toml"
    job.write_text(HEAD.format(extra="").replace("fit = {num_cpus = 2", "fit = {num_cpus = 3"))
    assert cli.main(["batch", str(job)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"npr-mi: error: {job}: resources.fit.num_cpus: 3, but the largest Ray node has 2 CPUs"]
    assert not (tmp_path / "out").exists()


BAD = [
    ("unknown top-level key", "scenes = ['a.xml']\n[jobs]\nname = 'x'\n[[styles]]\nstyle = 'gooch'\n",
     "jobs: unknown key"),
    ("key after a table", "[job]\nname = 'x'\nscenes = ['a.xml']\n", "job.scenes: unknown key"),
    ("not TOML", "scenes = [\n", "not valid TOML"),
    ("no sources", "[[styles]]\nstyle = 'gooch'\n", "lists no scenes and no datasets"),
    ("missing scene", "scenes = ['nope.xml']\n[[styles]]\nstyle = 'gooch'\n", "scenes[0].path: "),
    ("no styles", "scenes = ['a.xml']\n", "styles: expected at least one"),
    ("unknown style", "scenes = ['a.xml']\n[[styles]]\nstyle = 'watercolour'\n", "styles[0].style: expected one of"),
    ("bad style parameter", "scenes = ['a.xml']\n[[styles]]\nstyle = 'toon'\nparams = {levels = [0.1, 1, 2]}\n",
     "styles[0].params"),
    ("unknown parameter", "scenes = ['a.xml']\n[[styles]]\nstyle = 'gooch'\nparams = {blue = 1}\n",
     "styles[0].params: param blue: not a parameter of style gooch"),
    ("unknown style key", "scenes = ['a.xml']\n[[styles]]\nstyle = 'gooch'\ncolour = 1\n",
     "styles[0].colour: unknown key"),
    ("bad sweep value", "scenes = ['a.xml']\n[[styles]]\nstyle = 'lines'\nsweep = {'scan.alpha_min' = [0.1, -1]}\n",
     "styles[0].sweep(scan.alpha_min=-1)"),
    ("bad sweep key", "scenes = ['a.xml']\n[[styles]]\nstyle = 'lines'\nsweep = {'alpha_min' = [0.1]}\n",
     "styles[0].sweep.alpha_min: expected params.NAME"),
    ("unknown scan key", "scenes = ['a.xml']\n[[styles]]\nstyle = 'lines'\nscan = {amin = 0.1}\n",
     "styles[0].scan.amin: unknown parameter"),
    ("duplicate style names", "scenes = ['a.xml']\n[[styles]]\nstyle = 'gooch'\n[[styles]]\nstyle = 'gooch'\n",
     "styles[1].name: 'gooch' names two style entries"),
    ("duplicate sources", "scenes = ['a.xml', 'a.xml']\n[[styles]]\nstyle = 'gooch'\n",
     "scenes[1].name: 'a' is also the name of scenes[0]"),
    ("dataset res", "scenes = ['a.xml']\n[dataset]\nres = 4\n[[styles]]\nstyle = 'gooch'\n", "dataset: --res"),
    ("unknown fit field", "scenes = ['a.xml']\n[fit]\nlr = 1.0\n[[styles]]\nstyle = 'gooch'\n", "fit.lr: unknown key"),
    ("fit value", "scenes = ['a.xml']\n[fit]\nbatch_rays = 0\n[[styles]]\nstyle = 'gooch'\n", "fit: batch_rays"),
    ("render views", "scenes = ['a.xml']\n[render]\nviews = 'orbit:0'\n[[styles]]\nstyle = 'gooch'\n",
     "render.views: views: orbit:N needs N >= 1"),
    ("retries", "scenes = ['a.xml']\n[job]\nretries = 9\n[[styles]]\nstyle = 'gooch'\n",
     "job.retries: expected an integer in [0, 5]"),
    ("sweep value naming a folder", "scenes = ['a.xml']\n[[styles]]\nstyle = 'gooch'\n"
     "sweep = {'params.preset' = ['../x']}\n", "styles[0].sweep.params.preset: values must be numbers"),
    ("source named like an output", "scenes = [{path = 'a.xml', name = 'batch.json'}]\n[[styles]]\nstyle = 'gooch'\n",
     "scenes[0].name: 'batch.json' is the name of a batch output"),
    ("resources", "scenes = ['a.xml']\n[resources]\nrender = {num_gpus = -1}\n[[styles]]\nstyle = 'gooch'\n",
     "resources.render.num_gpus: expected an integer in [0, 64], got -1"),
    ("lines on a raw AOV", "scenes = ['a.xml']\n[[styles]]\nstyle = 'depth'\nedges = 'sobel'\n",
     "styles[0].edges: lines are drawn on the shaded styles"),
]


@pytest.mark.parametrize("text, expected", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_schema_errors_are_one_line_exit_2_and_write_nothing(tmp_path, capsys, text, expected):
    (tmp_path / "a.xml").write_text(sphere_scene_xml(0.8))
    job = tmp_path / "j.toml"
    job.write_text(text)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert cli.main(["batch", str(job), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"npr-mi: error: {job}: "), err
    assert expected in err[0], err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_example_jobs_and_the_sheet_layout_of_a_sweep():
    grid = load_job(ROOT / "scenes" / "jobs" / "styles_grid.toml")
    assert len(grid.sources) == 7 and [r.style for r in grid.renders] == ["blinn_phong", "gooch", "toon", "lines"]
    assert grid.n_units == 7 * (1 + 1 + 4) and grid.out == ROOT / "out" / "batch" / "styles_grid"
    sweep = load_job(ROOT / "scenes" / "jobs" / "scan_sweep.toml", out="elsewhere")
    assert sweep.out == Path(os.path.abspath("elsewhere"))
    cols = [r.column for r in sweep.renders]
    assert cols[:5] == [f"sigma_scan@sigma_min={v}" for v in (2, 4, 6, 8, 10)]
    assert cols[5] == "opacity_scan@A_min=0.4@alpha_min=0.05" and len(cols) == 14
    assert sweep.renders[5].lines["scan"] == {"A_min": 0.4, "alpha_min": 0.05}
    assert sweep.renders[0].lines["edges"] == "scan-sigma"

    class U:  # a finished render unit as _sheet_rows reads it
        def __init__(self, column):
            self.kind, self.source, self.column = "render", "spot", column
            self.status, self.result = "ok", {"images": [f"{column}_0.png", f"{column}_1.png"]}

    rows = _sheet_rows(sweep, [U(c) for c in cols])
    # σ_min: one row of 5; A_min x α_min: a 3 x 3 grid (one row per A_min)
    assert [len(cells) for _, cells in rows] == [5, 3, 3, 3]
    assert [label for label, _ in rows] == ["spot", "spot\nscan.A_min=0.4", "spot\nscan.A_min=0.6",
                                            "spot\nscan.A_min=0.8"]
    assert rows[2][1][2] == ("opacity_scan\nscan.alpha_min=0.2", "opacity_scan@A_min=0.6@alpha_min=0.2_0.png", None)


def test_an_unreachable_cluster_is_named_at_once():
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ValueError, match=rf"^--address 127.0.0.1:{port}: no Ray cluster answers there"):
        _check_reachable(f"127.0.0.1:{port}")
    with pytest.raises(ValueError, match="^RAY_ADDRESS x:y: expected HOST:PORT"):
        _check_reachable("x:y", "RAY_ADDRESS")
