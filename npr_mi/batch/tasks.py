"""What runs inside a Ray worker: one function per kind of unit (dataset, fit, render set).

Each function takes a ``ctx`` dict (``unit``: the unit's id, ``log``: the
file its attempts are appended to, ``variant``: the Mitsuba variant,
``threads``: the Dr.Jit thread count = the unit's CPUs) and returns a plain
dict (``path``, ``key``, ``reused``, ``outputs``, ``seconds``).  A fit takes
its dataset unit's result, a render set its fit's result: the driver passes
the Ray object references, so a unit starts when what it needs is done.

Datasets and fits are cached by content through :mod:`npr_mi.pipeline`;
a render set by :func:`render_key` (the fit's key and every render setting),
written as ``render.key.json`` inside the render folder, which is replaced
as a whole (rendered into a temporary folder, then renamed).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

#: Version of the render keys: bump it when what a render key covers changes.
RENDER_KEY_VERSION = 1
RENDER_KEY = "render.key.json"


def setup_worker(variant: str, threads: int) -> None:
    """Select ``variant`` (and register the plugins) and use ``threads`` Dr.Jit threads; no progress bars."""
    os.environ["NPR_MI_QUIET"] = "1"
    import drjit as dr

    import npr_mi

    npr_mi.set_variant(variant)
    dr.set_thread_count(max(1, int(threads)))


def _append(log, record: dict) -> None:
    if not log:
        return
    with open(log, "a", encoding="utf-8") as f:  # one short line per write: O_APPEND keeps lines whole
        f.write(json.dumps(record) + "\n")


@contextlib.contextmanager
def attempt(ctx: dict):
    """Record one attempt of a unit (start, end, seconds, error) in ``ctx['log']``; yield a timer."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    _append(ctx.get("log"), {"event": "start", "pid": os.getpid(), "host": socket.gethostname(),
                             "time": time.time()})
    clock = {"t0": t0}
    try:
        setup_worker(ctx["variant"], ctx["threads"])
        import drjit as dr
        import mitsuba as mi

        _append(ctx.get("log"), {"event": "setup", "variant": mi.variant(), "threads": dr.thread_count()})
        yield clock
    except BaseException as e:
        msg = str(e).splitlines()[0] if str(e) else ""
        _append(ctx.get("log"), {"event": "end", "seconds": time.perf_counter() - t0,
                                 "cpu_seconds": time.process_time() - cpu0,
                                 "error": f"{type(e).__name__}: {msg}" if msg else type(e).__name__})
        raise
    _append(ctx.get("log"), {"event": "end", "seconds": time.perf_counter() - t0,
                             "cpu_seconds": time.process_time() - cpu0, "error": None})


# ------------------------------------------------------------------ units ---
def dataset_unit(ctx: dict, scene: str, out_root: str, settings: dict, lines: bool) -> dict:
    """The dataset of ``scene`` under ``out_root/dataset`` (:func:`npr_mi.pipeline.ensure_dataset`)."""
    from ..pipeline import DATASET_KEY, ensure_dataset

    with attempt(ctx) as clock:
        st = ensure_dataset(scene, out_root, settings, lines=lines)
        return {"path": str(st.path), "key": st.key, "reused": st.reused,
                "outputs": [str(st.path), str(Path(out_root) / DATASET_KEY)],
                "seconds": time.perf_counter() - clock["t0"]}


def fit_unit(ctx: dict, dataset: dict, out_root: str, config: dict, seed: int, hide_lights: bool) -> dict:
    """The fit of ``dataset['path']`` at ``out_root/fit.npz`` (:func:`npr_mi.pipeline.ensure_fit`).

    ``dataset`` is a dataset unit's result (or ``{"path": folder}`` for a given dataset).
    """
    from ..fit.config import FitConfig
    from ..pipeline import FIT_KEY, ensure_fit

    with attempt(ctx) as clock:
        cfg = FitConfig.from_dict(config)
        st = ensure_fit(dataset["path"], cfg, out_root, seed=seed, hide_lights=hide_lights)
        return {"path": str(st.path), "key": st.key, "reused": st.reused, "dataset": dataset["path"],
                "outputs": [str(st.path), str(Path(out_root) / FIT_KEY)],
                "seconds": time.perf_counter() - clock["t0"]}


def render_key(fit_key: str, spec: dict) -> str:
    """Content key of a render set: the fit's key, the render settings and :data:`RENDER_KEY_VERSION`."""
    rec = {"version": RENDER_KEY_VERSION, "fit": fit_key, "spec": spec}
    return hashlib.sha256(json.dumps(rec, sort_keys=True).encode()).hexdigest()


def _cached(out: Path, key: str) -> list | None:
    """The files of the render set in ``out`` when it was made with ``key`` and is complete, else None."""
    try:
        rec = json.loads((out / RENDER_KEY).read_text())
    except (OSError, ValueError):
        return None
    files = rec.get("files") if isinstance(rec, dict) and rec.get("key") == key else None
    if not isinstance(files, list) or not all(isinstance(f, str) and "/" not in f and (out / f).is_file()
                                              for f in files):
        return None
    return files


def resolve_light(light: str, dataset) -> str:
    """``dataset`` → the dataset's first directional or point light (else the headlight); others unchanged."""
    if light != "dataset":
        return light
    from ..data.lights import read_lights
    from ..demo import light_spec

    p = Path(dataset) / "lights.json"
    return light_spec(read_lights(p)) if p.is_file() else "headlight"


def _check_replaceable(out: Path) -> bool:
    """True when ``out`` exists; ``ValueError`` when it is something npr-mi did not write (never replaced)."""
    if not (out.exists() or out.is_symlink()):
        return False
    if not out.is_dir() or out.is_symlink() or not ((out / "render.json").is_file() or not any(out.iterdir())):
        raise ValueError(f"{out}: exists and is not a render folder of npr-mi (not replacing it)")
    return True


def _swap(tmp: Path, out: Path) -> None:
    """Put the finished folder ``tmp`` at ``out``, replacing an earlier render set as a whole."""
    from ..utils import raise_if_interrupted, temp_prefix

    raise_if_interrupted()
    if _check_replaceable(out):
        old = out.with_name(temp_prefix(out).replace(".tmp-", ".old-") + "x")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def render_unit(ctx: dict, fit: dict, out_dir: str, spec: dict) -> dict:
    """One render set of a fit (:func:`npr_mi.stylize.render_fit`) into ``out_dir``, reused when its key matches.

    Parameters
    ----------
    ctx : dict
        See the module docstring.
    fit : dict
        The fit unit's result (``path``, ``key``, ``dataset``).
    out_dir : str
        The render folder (replaced as a whole).
    spec : dict
        :meth:`npr_mi.batch.job.RenderSpec.to_dict`.
    """
    from ..edges import LinesConfig
    from ..stylize import render_fit, style_params
    from ..shading.formulas import STYLES as SHADED
    from ..utils import remove_stale_temporaries, temp_prefix, write_json

    with attempt(ctx) as clock:
        out = Path(out_dir)
        key = render_key(fit["key"], spec)
        files = _cached(out, key)
        reused = files is not None
        if not reused:
            _check_replaceable(out)  # before the work, not after it
            light = resolve_light(spec["light"], fit["dataset"])
            lines = LinesConfig(**spec["lines"]).validate()
            params = style_params(spec["style"], spec["params"]) if spec["style"] in SHADED else None
            out.parent.mkdir(parents=True, exist_ok=True)
            remove_stale_temporaries(out, say=False)
            tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(out), dir=out.parent))
            try:
                written = render_fit(fit["path"], style=spec["style"], out_dir=tmp, light=light,
                                     views=spec["views"], res=spec["res"], background=tuple(spec["background"]),
                                     params=params, dataset=fit["dataset"], spp=spec["spp"],
                                     lines=lines if lines.active else None)
                files = sorted({Path(f).name for f in written} | {RENDER_KEY})
                write_json(tmp / RENDER_KEY, {"key": key, "fit": fit["path"], "fit_key": fit["key"],
                                              "light": light, "spec": spec, "files": files})
                _swap(tmp, out)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        images = sorted(f for f in files if f.endswith(".png"))
        return {"path": str(out), "key": key, "reused": reused, "images": [str(out / f) for f in images],
                "outputs": [str(out / f) for f in files], "seconds": time.perf_counter() - clock["t0"]}
