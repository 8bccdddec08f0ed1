"""The notebooks: committed without outputs, and executed (small settings) with the values they show checked."""
import json
import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("01_quickstart", "02_lines", "03_shading")


def test_committed_notebooks_have_no_outputs():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(NAMES)
    for name in NAMES:
        nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        nbformat.validate(nb)
        assert nb.metadata.kernelspec.name == "python3"
        assert "widgets" not in nb.metadata
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code, name
        for c in code:
            assert c.outputs == [] and c.execution_count is None, f"{name}: cell {c.id} keeps outputs"


def _run(name, tmp_path, monkeypatch):
    """Execute a notebook in the venv's kernel; return it and the JSON of RESULTS it prints last."""
    # run the notebooks' `python3` kernel on this interpreter (the venv's), whatever kernelspecs
    # the user has installed: JUPYTER_PATH comes first in the kernelspec search
    spec = tmp_path / "jupyter" / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (npr-mi tests)", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    monkeypatch.setenv("PATH", str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    monkeypatch.setenv("NPR_MI_NB_SMALL", "1")
    monkeypatch.setenv("NPR_MI_NB_OUT", str(tmp_path))
    monkeypatch.setenv("NPR_MI_QUIET", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.data]
    last = "".join(o.text for o in nb.cells[-1].outputs if o.output_type == "stream")
    return nb, images, json.loads(last)


def test_quickstart_fits_spot_and_draws_gooch_with_lines(tmp_path, monkeypatch):
    _, images, r = _run("01_quickstart", tmp_path, monkeypatch)
    assert len(images) == 2
    # a real fit on 12 views of 32², 16³ → 32³: opaque where the cow is, depth and shape right
    assert r["mask_iou"] > 0.85
    assert r["psnr"] > 20.0
    assert r["depth_rel_err"] < 0.05
    assert r["normal_mae_deg"] < 30.0
    assert r["silhouette_f"] > 0.8  # the scan of the fitted field against the mesh's silhouette
    assert r["gooch_finite"] and r["gooch_lines_darker"] > 0.3  # dark silhouettes drawn over Gooch
    assert (tmp_path / "01_quickstart" / "fit.npz").is_file()
    assert (tmp_path / "01_quickstart" / "fit.key.json").is_file()


def test_lines_notebook_sweeps_the_scan_parameters(tmp_path, monkeypatch):
    _, images, r = _run("02_lines", tmp_path, monkeypatch)
    assert len(images) == 2
    sig, alp, amin = r["sigma_min_f"], r["alpha_min_f"], r["A_min_f"]
    assert sorted(map(float, sig)) == [2.0, 6.0, 10.0] and len(alp) == 3 and len(amin) == 3
    assert all(f > 0.8 for row in (sig, alp, amin) for f in row.values())
    # σ_min = 2 catches the soft outer tail of the shell: lines too far out, lower F than σ_min = 10
    assert sig["10.0"] > sig["2.0"] + 0.03
    assert amin["0.6"] > amin["0.2"] + 0.02
    assert r["image_f"]["canny"] > 0.8 and r["image_f"]["sobel"] > 0.7


def test_shading_notebook_styles_behave(tmp_path, monkeypatch):
    _, images, r = _run("03_shading", tmp_path, monkeypatch)
    assert len(images) == 3
    area = r["highlight_area"]  # shininess 8, 32, 128: the highlight shrinks
    assert area[0] > area[1] > area[2] > 0
    w = r["gooch_warmth"]  # (red − blue on the lit side, on the dark side)
    for k in ("Gooch 1998", "paper preset", "strong (b=y=0.8)"):
        assert w[k][0] > 0.1 and w[k][1] < -0.05, (k, w[k])
    assert w["strong (b=y=0.8)"][0] > w["Gooch 1998"][0]
    assert w["albedo only (b=y=0)"][1] > 0  # no blue added: no cool side
    assert r["toon_bands"] == {"2 bands": 2, "3 bands": 3, "4 bands": 4}
