"""SIGKILL at random moments, then the same command again: a complete result equal to an uninterrupted run.

``npr-mi dataset`` renders seeded views, so the files must be identical; ``npr-mi fit``
with ``--threads 1`` (and ``--resume`` after the kill) must give the grids of the
uninterrupted fit bit for bit.  No temporary, lock or checkpoint may remain.
"""
import hashlib
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import sphere_scene_xml

pytestmark = pytest.mark.xdist_group("kill")

DATASET = ["--views", "6", "--test-views", "2", "--res", "16", "--spp", "4"]
FIT = ["--preset", "fast", "--iterations", "2,2"]
SEEDS = (1, 2)


def _cli(*argv):
    return [sys.executable, "-m", "npr_mi.cli", "--quiet", "--threads", "1", *argv]


def _env():
    return {**os.environ, "NPR_MI_QUIET": "1"}


def _timed(cwd, argv):
    t0 = time.monotonic()
    r = subprocess.run(argv, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return time.monotonic() - t0


def _kill_at(cwd, argv, delay):
    p = subprocess.Popen(argv, cwd=cwd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        p.wait(timeout=delay)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGKILL)
        p.wait()
    return p.returncode


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("kill")
    (root / "ball.xml").write_text(sphere_scene_xml(0.8))
    return root / "ball.xml"


@pytest.fixture(scope="module")
def reference(scene):
    """An uninterrupted dataset and fit, and how long each took."""
    root = scene.parent
    t_ds = _timed(root, _cli("dataset", str(scene), "ref", *DATASET))
    t_fit = _timed(root, _cli("fit", "ref", "ref.npz", *FIT))
    return {"dataset": root / "ref", "fit": root / "ref.npz", "t_dataset": t_ds, "t_fit": t_fit}


@pytest.mark.parametrize("seed", SEEDS)
def test_killed_dataset_then_rerun_equals_an_uninterrupted_one(scene, reference, tmp_path, seed):
    delay = random.Random(seed).uniform(0.3, 1.0) * reference["t_dataset"]
    argv = _cli("dataset", str(scene), "o", *DATASET)
    _kill_at(tmp_path, argv, delay)
    # the killed run either finished (then o is complete) or left nothing usable; run it again if needed
    if not (tmp_path / "o").exists():
        r = subprocess.run(argv, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]  # no .o.tmp-*, no .o.lock
    assert _tree(tmp_path / "o") == _tree(reference["dataset"])


def _grids(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files if k != "meta"}


@pytest.mark.parametrize("seed", SEEDS)
def test_killed_fit_then_resume_equals_an_uninterrupted_one(reference, tmp_path, seed):
    import shutil

    shutil.copytree(reference["dataset"], tmp_path / "ds")
    delay = random.Random(100 + seed).uniform(0.3, 1.0) * reference["t_fit"]
    rc = _kill_at(tmp_path, _cli("fit", "ds", "f.npz", *FIT), delay)
    if rc != 0:
        r = subprocess.run(_cli("fit", "ds", "f.npz", *FIT, "--resume"), cwd=tmp_path, env=_env(),
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "f.npz"]  # no checkpoint, no temporary
    got, ref = _grids(tmp_path / "f.npz"), _grids(reference["fit"])
    assert sorted(got) == sorted(ref)
    for k in ref:
        assert np.array_equal(got[k], ref[k]), k
