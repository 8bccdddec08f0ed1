"""Hostile input through the real command line (subprocesses of ``python -m npr_mi.cli``).

Every case must end with exit status 2 (130 for SIGINT), exactly one stderr line
``npr-mi: error: ...`` naming the argument or file, no traceback, no new file and
every existing file unchanged (hashes before and after).  The world — a tiny
dataset, a tiny fit, a density-only field, folders of user files — is built once
for the module.
"""
import hashlib
import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from helpers import sphere_scene_xml

TINY = ["--views", "3", "--test-views", "2", "--res", "16", "--spp", "4"]

pytestmark = pytest.mark.xdist_group("hostile_cli")  # one worker builds the world once


# ------------------------------------------------------------------ the world ---
@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from npr_mi.data import make_dataset
    from npr_mi.data.dataset import DatasetConfig
    from npr_mi.field.grid import Field
    from npr_mi.field.io import save_field
    from npr_mi.fit import fit
    from npr_mi.fit.config import preset

    root = tmp_path_factory.mktemp("hostile")
    (root / "ball.xml").write_text(sphere_scene_xml(0.8))
    (root / "huge.xml").write_text(sphere_scene_xml(50.0))  # a sphere around every camera
    make_dataset(root / "ball.xml", root / "ds0", DatasetConfig(views=3, test_views=2, res=16, spp=4))
    fit(root / "ds0", root / "fit0.npz", config=preset("fast").replace(iterations=(1, 1)))
    s = np.zeros((16, 16, 16), np.float32)
    s[4:12, 4:12, 4:12] = 50.0
    box = dict(bbox_min=np.array([-1.0, -1, -1]), bbox_max=np.array([1.0, 1, 1]))
    save_field(Field(sigma=s, meta={"fit_config": {"preset": "fast"}}, **box), root / "sigma_only.npz")
    (root / "p").mkdir()  # a user's folder: the scene and a file of theirs
    (root / "p" / "scene.xml").write_text(sphere_scene_xml(0.8))
    (root / "p" / "notes.txt").write_text("my notes\n")
    (root / "photos").mkdir()  # not written by npr-mi
    (root / "photos" / "a.jpg").write_bytes(b"\xff\xd8 not really")
    (root / "adir.ply").mkdir()
    (root / "adir.json").mkdir()
    (root / "adir.npz").mkdir()
    if os.geteuid() != 0:
        ro = root / "ro"
        ro.mkdir()
        ro.chmod(0o555)
    else:  # root writes through file modes: sysfs refuses new files even to root
        ro = Path("/sys")
    with pytest.raises(OSError):
        (ro / "probe").write_text("x")
    yield SimpleNamespace(root=root, ro=ro)
    if ro != Path("/sys"):
        ro.chmod(0o755)


def _snapshot(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root) + "/"] = "dir"
        for f in filenames:
            p = os.path.join(dirpath, f)
            out[os.path.relpath(p, root)] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
    return out


_LAUNCH = """import resource, runpy, signal, sys
limit = int(sys.argv.pop(1))
if limit >= 0:  # files larger than this cannot be written, as on a full disk
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
sys.argv[0] = "npr-mi"
runpy.run_module("npr_mi.cli", run_name="__main__", alter_sys=True)
"""


def _run(root, argv, env=None, full_disk=-1, timeout=300):
    e = {**os.environ, "NPR_MI_QUIET": "1", **(env or {})}
    return subprocess.run([sys.executable, "-c", _LAUNCH, str(full_disk), *argv], cwd=root, env=e,
                          capture_output=True, text=True, timeout=timeout)


def _stderr_lines(r):
    # Dr.Jit's own notice when its kernel cache cannot be written (the full-disk cases) is not ours
    return [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("jit_kernel_write")]


def _assert_one_line(r, *needles, rc=2):
    lines = _stderr_lines(r)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == rc, (r.returncode, r.stderr)
    assert len(lines) == 1 and lines[0].startswith("npr-mi: error: "), r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _refused(world, argv, *needles, env=None):
    before = _snapshot(world.root)
    r = _run(world.root, argv, env)
    after = _snapshot(world.root)
    line = _assert_one_line(r, *needles)
    assert after == before, {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
    return line


# ------------------------------------------------------------------ refusals ---
def _ro(w):
    return str(w.ro)


# id -> (argv, needles..., and optionally {"env": ..., "full_disk": bytes}); argv items may be
# functions of the world (for the read-only location).
CASES = {
    # data loss: an output that is an input, lies inside an input folder, or holds one
    "eval_json_is_the_fit": (["eval", "fit0.npz", "ds0", "--json", "fit0.npz"], "--json fit0.npz", "FIT"),
    "eval_json_in_dataset": (["eval", "fit0.npz", "ds0", "--json", "ds0/transforms_test.json"],
                             "--json ds0/transforms_test.json", "DATASET"),
    "fit_out_in_dataset": (["fit", "ds0", "ds0/field.npz", "--preset", "fast"], "OUT ds0/field.npz", "DATASET"),
    "render_out_is_dataset": (["render", "fit0.npz", "--dataset", "ds0", "--style", "depth", "--out", "ds0"],
                              "--out ds0", "--dataset"),
    "render_video_in_dataset": (["render", "fit0.npz", "--dataset", "ds0", "--out", "r1", "--video",
                                 "ds0/v.gif"], "--video ds0/v.gif", "--dataset"),
    "export_mesh_onto_fit": (["export-mesh", "fit0.npz", "fit0.npz"], "fit0.npz"),
    "dataset_overwrite_scene_folder": (["dataset", "p/scene.xml", "p", "--overwrite", *TINY], "OUT p", "SCENE"),
    "dataset_overwrite_user_folder": (["dataset", "ball.xml", "photos", "--overwrite", *TINY], "photos",
                                      "written by npr-mi"),
    # silent wrong results refused
    "fit_zero_iterations": (["fit", "ds0", "f0.npz", "--preset", "fast", "--iterations", "0,0"], "--iterations"),
    # output paths that are folders
    "export_mesh_out_is_dir": (["export-mesh", "fit0.npz", "adir.ply"], "adir.ply", "directory"),
    "eval_json_is_dir": (["eval", "fit0.npz", "ds0", "--json", "adir.json"], "adir.json", "directory"),
    "fit_out_is_dir": (["fit", "ds0", "adir.npz", "--preset", "fast"], "adir.npz", "directory"),
    # read-only location: checked before the work, the output named (not a hidden temporary)
    "read_only_fit": (["fit", "ds0", lambda w: f"{w.ro}/f.npz", "--preset", "fast"], _ro, "cannot write"),
    "read_only_eval_json": (["eval", "fit0.npz", "ds0", "--json", lambda w: f"{w.ro}/r.json"], _ro,
                            "cannot write"),
    "read_only_render_out": (["render", "fit0.npz", "--style", "depth", "--out", lambda w: f"{w.ro}/r"], _ro,
                             "cannot write"),
    "read_only_video": (["render", "fit0.npz", "--style", "depth", "--out", "r2", "--video",
                         lambda w: f"{w.ro}/v.gif"], _ro, "cannot write"),
    "read_only_export_mesh": (["export-mesh", "fit0.npz", lambda w: f"{w.ro}/m.ply"], _ro, "cannot write"),
    # full disk (RLIMIT_FSIZE): the write fails after the work, the output is named, nothing is left
    "full_disk_eval_json": (["eval", "fit0.npz", "ds0", "--json", "full.json"], "full.json", "cannot write",
                            {"full_disk": 256}),
    "full_disk_export_mesh": (["export-mesh", "sigma_only.npz", "full.ply"], "full.ply", "cannot write",
                              {"full_disk": 256}),
    "full_disk_render": (["render", "sigma_only.npz", "--style", "depth", "--views", "orbit:2", "--res", "16",
                          "--out", "full"], "full/depth_000", "cannot write", {"full_disk": 16}),
    # variants
    "variant_mono": (["--variant", "llvm_ad_mono", "eval", "fit0.npz", "ds0"], "llvm_ad_mono"),
    "variant_unknown": (["--variant", "nonsense", "eval", "fit0.npz", "ds0"], "nonsense"),
    "variant_unknown_in_environment": (["eval", "fit0.npz", "ds0"], "nonsense",
                                       {"env": {"NPR_MI_VARIANT": "nonsense"}}),
    "variant_cuda_without_gpu": (["--variant", "cuda_ad_rgb", "eval", "fit0.npz", "ds0"], "cuda_ad_rgb",
                                 {"env": {"CUDA_VISIBLE_DEVICES": ""}}),
    # a field with σ only
    "sigma_only_render_rgb": (["render", "sigma_only.npz", "--style", "rgb", "--out", "r3"], "sigma_only.npz"),
    "sigma_only_eval": (["eval", "sigma_only.npz", "ds0"], "sigma_only.npz"),
    # upper bounds, refused before allocating, with the limit in the message
    "render_res": (["render", "fit0.npz", "--res", "100000", "--out", "r4"], "--res", "4096"),
    "render_spp": (["render", "fit0.npz", "--spp", "100000000", "--out", "r5"], "--spp", "64"),
    "render_line_weight": (["render", "fit0.npz", "--line-weight", "1e6,1e6", "--out", "r6"], "--line-weight",
                           "32"),
    "render_fps": (["render", "fit0.npz", "--fps", "1e-9", "--video", "v.gif", "--out", "r7"], "--fps", "0.1"),
    "render_orbit": (["render", "fit0.npz", "--views", "orbit:100000000", "--out", "r8"], "--views", "3600"),
    "dataset_res": (["dataset", "ball.xml", "d1", "--res", "100000"], "--res", "4096"),
    "dataset_spp": (["dataset", "ball.xml", "d2", "--spp", "100000000"], "--spp", "4096"),
    "dataset_spp_float": (["dataset", "ball.xml", "d3", "--spp", "1e8"], "--spp"),
    "missing_required": (["render", "fit0.npz"], "--out"),
}


def _case(world, case):
    argv, *rest = CASES[case]
    opts = rest.pop() if rest and isinstance(rest[-1], dict) else {}
    argv = [a(world) if callable(a) else a for a in argv]
    needles = [n(world) if callable(n) else n for n in rest]
    return ["--quiet", *argv], needles, opts


@pytest.fixture(scope="module")
def refusals(world):
    """Every case of CASES run at once (subprocesses in parallel); the world hashed before and after."""
    from concurrent.futures import ThreadPoolExecutor

    before = _snapshot(world.root)

    def one(case):
        argv, _, opts = _case(world, case)
        return case, _run(world.root, argv, opts.get("env"), opts.get("full_disk", -1))

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = dict(pool.map(one, sorted(CASES)))
    after = _snapshot(world.root)
    return results, {k for k in set(before) | set(after) if before.get(k) != after.get(k)}


@pytest.mark.parametrize("case", sorted(CASES))
def test_refused_in_one_line(world, refusals, case):
    _, needles, _ = _case(world, case)
    line = _assert_one_line(refusals[0][case], *needles)
    assert ".tmp-" not in line  # the output is named, not a hidden temporary


def test_refusals_write_and_change_nothing(refusals):
    assert refusals[1] == set()


def test_dataset_overwrite_keeps_files_npr_mi_did_not_write(world, tmp_path):
    """--overwrite replaces an npr-mi dataset folder, but never one holding a user's file."""
    import shutil

    ours = world.root / "ds_copy"
    shutil.copytree(world.root / "ds0", ours)
    (ours / "mine.txt").write_text("keep me\n")
    try:
        _refused(world, ["--quiet", "dataset", "ball.xml", "ds_copy", "--overwrite", *TINY], "ds_copy", "mine.txt")
        (ours / "mine.txt").unlink()
        r = _run(world.root, ["--quiet", "dataset", "ball.xml", "ds_copy", "--overwrite", *TINY])
        assert r.returncode == 0, r.stderr
        assert json.loads((ours / "meta.json").read_text())["settings"]["views"] == 3
    finally:
        shutil.rmtree(ours, ignore_errors=True)


def test_unknown_variant_in_the_environment_still_shows_help(world):
    r = _run(world.root, ["--help"], env={"NPR_MI_VARIANT": "nonsense"})
    assert r.returncode == 0 and "usage: npr-mi" in r.stdout and r.stderr == "", r.stderr


# ------------------------------------------------------- legitimate, correct ---
def test_render_out_never_mixes_two_runs(world):
    """A second render into the same folder replaces the first one's frames; the user's files stay."""
    out = world.root / "r_swap"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    try:
        base = ["--quiet", "render", "fit0.npz", "--res", "16", "--out", "r_swap"]
        assert _run(world.root, base + ["--style", "depth", "--views", "orbit:3"]).returncode == 0
        assert len(list(out.glob("depth_*.png"))) == 3
        r = _run(world.root, base + ["--style", "normal", "--views", "orbit:1"])
        assert r.returncode == 0, r.stderr
        names = sorted(p.name for p in out.iterdir())
        assert names == ["normal_000.exr", "normal_000.png", "notes.txt", "render.json"], names
        info = json.loads((out / "render.json").read_text())
        assert info["style"] == "normal" and info["files"] == ["normal_000.exr", "normal_000.png"]
    finally:
        import shutil

        shutil.rmtree(out, ignore_errors=True)


def test_a_huge_sphere_is_a_legitimate_scene(world, tmp_path):
    """A sphere of radius 50 (larger than the default camera distance): exit 0 and a framed object."""
    import imageio.v3 as iio

    r = _run(tmp_path, ["--quiet", "dataset", str(world.root / "huge.xml"), "dsh", *TINY])
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    for i in range(3):
        alpha = iio.imread(tmp_path / "dsh" / "train" / f"r_{i}.png")[..., 3]
        assert alpha.min() == 0 and alpha.max() == 255  # background around the object
        assert iio.imread(tmp_path / "dsh" / "train" / f"r_{i}_silhouette.png").any()


def test_concurrent_datasets_exactly_one_wins(world, tmp_path):
    argv = [sys.executable, "-m", "npr_mi.cli", "--quiet", "dataset", str(world.root / "ball.xml"), "o", *TINY]
    procs = [subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = [(p.wait(timeout=300), p.stdout.read(), p.stderr.read()) for p in procs]
    assert sorted(rc for rc, _, _ in results) == [0, 2], results
    err = next(e for rc, _, e in results if rc == 2).strip()
    assert len(err.splitlines()) == 1 and err.startswith("npr-mi: error: ") and " o" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]  # no lock, no temporary left
    assert (tmp_path / "o" / "meta.json").is_file()


def test_sigint_is_one_line_and_exit_130(world, tmp_path):
    # long enough (about a minute uninterrupted) that the interrupts below are repeated before it can end
    argv = [sys.executable, "-m", "npr_mi.cli", "--quiet", "dataset", str(world.root / "ball.xml"), "o",
            "--views", "2000", "--test-views", "2", "--res", "16", "--spp", "4"]
    p = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not list(tmp_path.glob(".o.tmp-*/train/r_0.png")) and time.monotonic() - t0 < 120:
        time.sleep(0.05)  # interrupt in the middle of the renders
    # Mitsuba winds a render down on SIGINT instead of raising (its own handler is installed while it
    # renders), so an interrupt that lands inside a render is repeated until the run stops
    for _ in range(20):
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=3)
            break
        except subprocess.TimeoutExpired:
            continue
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and err == "npr-mi: interrupted\n", (p.returncode, err)
    assert list(tmp_path.iterdir()) == []  # the half-written dataset and the lock are gone


#: Script lines that make ``npr-mi fit`` run the script's function VERB instead of the fit.
_AS_FIT = r"""
real = cli.build_parser
def parser():
    p = real()
    parse = p.parse_args
    p.parse_args = lambda argv=None: type(parse(argv))(**{**vars(parse(argv)), "func": VERB})
    return p
cli.build_parser = parser
"""

_STUCK = r"""
import ctypes, signal, sys
from pathlib import Path
from npr_mi import cli
from npr_mi.utils import atomic_path, output_lock

def stuck(args):
    out = Path("o.npz")
    with output_lock(out), atomic_path(out) as tmp:
        Path(tmp).write_text("half")
        libc = ctypes.CDLL(None)
        m, c = ctypes.create_string_buffer(128), ctypes.create_string_buffer(128)  # zeroed: initialisers
        libc.pthread_mutex_lock(m)
        # native code that never returns, on a thread the signal does not interrupt (it is
        # delivered to another thread, where Python's handler still records it)
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        print("ready", flush=True)
        libc.pthread_cond_wait(c, m)

""" + _AS_FIT.replace("VERB", "stuck") + r"""
cli.INTERRUPT_GRACE_S = 1.0
sys.argv = ["npr-mi", "--quiet", "fit", "ds", "o.npz"]
sys.exit(cli.main())
"""


def test_ctrl_c_stops_a_run_stuck_in_native_code(tmp_path):
    """Ctrl-C ends a run whose main thread never returns from native code (as a render wound down by
    Mitsuba's own handler can): exit 130, one line, its temporary and its lock removed."""
    p = subprocess.Popen([sys.executable, "-c", _STUCK], cwd=tmp_path, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline() == "ready\n"
    assert sorted(q.name for q in tmp_path.iterdir())[0] == ".o.npz.lock"  # and the temporary
    assert len(list(tmp_path.iterdir())) == 2
    time.sleep(1.0)  # let it enter the wait: a signal that comes earlier is KeyboardInterrupt in Python
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()  # a run that did not stop must not outlive the test
    assert p.returncode == 130 and err == "npr-mi: interrupted\n", (p.returncode, err)
    assert 0.9 < time.monotonic() - t0 < 30  # after the grace period, not before
    assert list(tmp_path.iterdir()) == []


_LOST = r"""
import os, signal, sys
from pathlib import Path
from npr_mi import cli
from npr_mi.utils import atomic_path

CASE = sys.argv[1]

class Reader:
    def __del__(self):
        raise KeyboardInterrupt  # as when Ctrl-C lands while a destructor runs

def lost(args):
    if CASE == "destructor":
        Reader()  # collected at once: Python reports the KeyboardInterrupt and carries on
    else:
        try:  # a library that swallows the KeyboardInterrupt of a real SIGINT
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10000):
                pass
        except KeyboardInterrupt:
            pass
    for _ in range(10000):
        pass
    with atomic_path(Path("o.npz")) as tmp:
        Path(tmp).write_text("complete")
    print("published", flush=True)

""" + _AS_FIT.replace("VERB", "lost") + r"""
sys.argv = ["npr-mi", "--quiet", "fit", "ds", "o.npz"]
sys.exit(cli.main())
"""


@pytest.mark.parametrize("case", ["destructor", "swallowed"])
def test_a_lost_interrupt_still_stops_the_run(tmp_path, case):
    """A Ctrl-C whose KeyboardInterrupt is lost on the way (raised inside a destructor, or caught by
    a library) still ends the run: exit 130, one line, and the output it was writing is not
    published."""
    p = subprocess.run([sys.executable, "-c", _LOST, case], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert (p.returncode, p.stderr, p.stdout) == (130, "npr-mi: interrupted\n", ""), (p.returncode, p.stderr)
    assert list(tmp_path.iterdir()) == []


def test_interrupt_inside_a_constructor_stays_one_line(monkeypatch, capsys):
    """SIGINT can land inside a writer's constructor (imageio's Pillow plugin, before its buffers
    exist); its destructor then fails when the object is collected. That is not news after an
    interrupt: the run still prints one line and exits 130."""
    import gc

    from npr_mi import cli

    class HalfBuilt:
        def __init__(self):
            raise KeyboardInterrupt

        def __del__(self):
            self.buffers.clear()  # AttributeError: the constructor never got this far

    def verb(args):
        HalfBuilt()

    real = cli.build_parser

    def parser():
        p = real()
        parse = p.parse_args
        p.parse_args = lambda argv: SimpleNamespace(**{**vars(parse(argv)), "func": verb})
        return p

    monkeypatch.setattr(cli, "build_parser", parser)
    monkeypatch.setattr(sys, "unraisablehook", sys.unraisablehook)  # main installs its own
    assert cli.main(["--quiet", "fit", "ds", "out.npz"]) == 130
    gc.collect()
    assert capsys.readouterr().err == "npr-mi: interrupted\n"
    cli._INTERRUPTED = False  # outside an interrupt, a destructor's error still shows

    class Broken:
        def __del__(self):
            raise AttributeError("broken destructor")

    Broken()
    gc.collect()
    assert "broken destructor" in capsys.readouterr().err


def test_strict_json():
    """Every JSON npr-mi writes is strict: a non-finite number is written as null and reported."""
    from npr_mi.utils import dumps_strict, finite_json

    clean, nulled = finite_json({"psnr": float("nan"), "views": 2, "s": [1.0, np.float32("inf")]})
    assert clean == {"psnr": None, "views": 2, "s": [1.0, None]} and nulled == ["psnr", "s[1]"]
    with pytest.raises(ValueError):
        dumps_strict({"psnr": float("nan")})
