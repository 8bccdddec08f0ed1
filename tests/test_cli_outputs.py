"""The output rules every verb shares (npr_mi.utils): inputs are never outputs, writability before the
work, atomic writes that name the output, one writer at a time, stale temporaries removed, strict JSON."""
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from npr_mi.utils import (OutputError, atomic_path, check_output, output_lock, remove_stale_temporaries,
                          temp_prefix, write_json)


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_an_input_is_never_an_output(tmp_path):
    fit = tmp_path / "fit.npz"
    fit.write_bytes(b"x")
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "transforms_test.json").write_text("{}")
    inputs = [("FIT", fit), ("DATASET", ds)]
    with pytest.raises(OutputError, match=r"--json .*fit.npz: is the input FIT"):
        check_output(fit, "--json", inputs)
    with pytest.raises(OutputError, match="lies inside the input DATASET"):
        check_output(ds / "transforms_test.json", "--json", inputs)
    with pytest.raises(OutputError, match="lies inside the input DATASET"):
        check_output(ds / "sub" / "new.json", "--json", inputs)
    os.link(fit, tmp_path / "alias.npz")  # the same file under another name
    with pytest.raises(OutputError, match="is the input FIT"):
        check_output(tmp_path / "alias.npz", "--json", inputs)
    (tmp_path / "link").symlink_to(ds)
    with pytest.raises(OutputError, match="lies inside the input DATASET"):
        check_output(tmp_path / "link" / "r.json", "--json", inputs)
    # a folder that is replaced as a whole must not hold an input either
    with pytest.raises(OutputError, match="holds the input FIT"):
        check_output(tmp_path, "OUT", inputs, folder=True, replaces=True)
    assert check_output(tmp_path / "report.json", "--json", inputs) == tmp_path / "report.json"
    assert check_output(tmp_path / "renders", "--out", inputs, folder=True) == tmp_path / "renders"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alias.npz", "ds", "fit.npz", "link"]


def test_kind_and_location_are_checked_first(tmp_path):
    (tmp_path / "d.json").mkdir()
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="d.json: is a directory"):
        check_output(tmp_path / "d.json", "--json")
    with pytest.raises(OutputError, match="exists and is not a directory"):
        check_output(tmp_path / "f", "--out", folder=True)
    with pytest.raises(OutputError, match=r"cannot write here \(.*f is not a directory\)"):
        check_output(tmp_path / "f" / "x.json", "--json")


def test_atomic_write_failure_names_the_output(tmp_path, monkeypatch):
    out = tmp_path / "r.json"
    out.write_text("old")
    with pytest.raises(OutputError, match=r"r.json: cannot write \(No space left on device\)") as e:
        with atomic_path(out) as tmp:
            tmp.write_text("half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
    assert ".tmp-" not in str(e.value)
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path, capsys):
    out = tmp_path / "ds"
    dead = _dead_pid()
    stale_dir = tmp_path / f".ds.tmp-{dead}-abc"
    stale_dir.mkdir()
    (stale_dir / "half.png").write_bytes(b"x")
    stale_file = tmp_path / f".ds.tmp-{dead}-x.npz"
    stale_file.write_bytes(b"x")
    live = tmp_path / f".ds.tmp-{os.getppid()}-live"  # a live process's write in progress
    live.mkdir()
    mine = Path(str(tmp_path / temp_prefix(out)) + "now")
    mine.mkdir()
    other = tmp_path / f".dsx.tmp-{dead}-a"  # another output's temporary
    other.mkdir()
    removed = remove_stale_temporaries(out)
    assert sorted(removed) == sorted([stale_dir, stale_file])
    assert live.exists() and mine.exists() and other.exists()
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(line.startswith("npr-mi: removed ") and str(dead) in line for line in err)


def test_one_writer_at_a_time(tmp_path, capsys):
    out = tmp_path / "o"
    lock = tmp_path / ".o.lock"
    lock.write_text(f"{os.getppid()}\n")  # held by a live process
    with pytest.raises(OutputError, match=rf"OUT .*o: process {os.getppid()} is writing it"):
        with output_lock(out):
            pass
    lock.write_text(f"{_dead_pid()}\n")  # left by a killed run: taken over, and said so
    with output_lock(out) as held:
        assert held.read_text().strip() == str(os.getpid())
    assert not lock.exists()
    assert "a lock left by an interrupted run" in capsys.readouterr().err


def test_json_is_strict(tmp_path):
    p = tmp_path / "r.json"
    nulled = write_json(p, {"psnr": float("nan"), "views": [1, float("-inf")], "ok": 1.5})
    assert nulled == ["psnr", "views[1]"]

    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    assert json.loads(p.read_text(), parse_constant=no_constants) == {"psnr": None, "views": [1, None], "ok": 1.5}
