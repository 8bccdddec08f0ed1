"""Reading and checking a job file: TOML → :class:`Job` (sources, styles × sweep points, settings).

Every key and value is checked before any work starts; a mistake raises
:class:`JobError` whose message starts with the job file and the dotted key
(``jobs/x.toml: styles[1].params.b: must be <= ...``).  The schema is
described in :mod:`npr_mi.batch`.
"""
from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field as dc_field
from pathlib import Path

from .checks import JobError, _Check, _relative, _shown  # noqa: F401  (JobError re-exported)
from .styles import _RENDER, RenderSpec, _render_settings, _styles  # noqa: F401  (RenderSpec re-exported)

#: Default folder of a job's outputs (relative to the current directory), ``<stem>`` is the job file's.
DEFAULT_OUT = "out/batch/{stem}"
#: Upper bounds checked before anything runs.
MAX_UNITS = 10_000
MAX_RETRIES = 5
#: Default resources of each kind of unit: Ray CPUs (= Dr.Jit threads) and memory in MiB.
DEFAULT_RESOURCES = {"dataset": (1, 1024), "fit": (1, 2048), "render": (1, 1024)}

_TOP = ("job", "dataset", "fit", "render", "resources", "scenes", "datasets", "styles")
_JOB = ("name", "out", "retries", "sheet_view")


@dataclass
class Source:
    """A scene to render into a dataset, or an existing dataset folder."""

    name: str
    kind: str          # "scene" or "dataset"
    path: Path         # absolute


@dataclass
class Job:
    """A checked job: what to make, where, with which resources."""

    path: Path
    name: str
    out: Path
    sources: list
    renders: list
    dataset: dict = dc_field(default_factory=dict)    # DatasetConfig fields
    gt_lines: bool = True
    fit: dict = dc_field(default_factory=dict)        # FitConfig.to_dict() of the resolved config
    fit_seed: int = 0
    hide_lights: bool = False
    resources: dict = dc_field(default_factory=dict)  # kind -> {"num_cpus", "num_gpus", "memory_mb"}
    retries: int = 1
    sheet_view: int = 0

    def fit_config(self):
        """The resolved :class:`~npr_mi.fit.config.FitConfig`."""
        from ..fit.config import FitConfig

        return FitConfig.from_dict(self.fit)

    @property
    def n_units(self) -> int:
        scenes = sum(s.kind == "scene" for s in self.sources)
        return scenes + len(self.sources) * (1 + len(self.renders))


# ----------------------------------------------------------------- sources ---
def _sources(c: _Check, doc: dict, base: Path) -> list:
    out, seen = [], {}
    for kind, key in (("scene", "scenes"), ("dataset", "datasets")):
        items = doc.get(key, [])
        if not isinstance(items, list):
            c.fail(key, f"expected a list of paths or tables, got {_shown(items)}")
        for i, item in enumerate(items):
            where = f"{key}[{i}]"
            if isinstance(item, str):
                item = {"path": item}
            c.table(where, item, ("path", "name"))
            if "path" not in item:
                c.fail(where, "needs a path")
            path = _relative(base, c.string(f"{where}.path", item["path"]))
            if kind == "scene" and not path.is_file():
                c.fail(f"{where}.path", f"{path}: no such scene file")
            if kind == "dataset" and not (path / "transforms_train.json").is_file():
                c.fail(f"{where}.path", f"{path}: not a dataset folder (no transforms_train.json)")
            default = path.parent.name if kind == "dataset" and path.name == "dataset" else path.stem
            name = c.name(f"{where}.name", item.get("name", re.sub(r"[^A-Za-z0-9_.-]", "_", default)))
            if name in ("batch.json", "sheet.png"):
                c.fail(f"{where}.name", f"{name!r} is the name of a batch output (give the source another name)")
            if name in seen:
                c.fail(f"{where}.name", f"{name!r} is also the name of {seen[name]} (give one a name = ...)")
            seen[name] = where
            out.append(Source(name, kind, path))
    if not out:
        c.fail("", "lists no scenes and no datasets (scenes = [...] or datasets = [...])")
    return out


# -------------------------------------------------------------- settings ---
def _dataset(c: _Check, t: dict) -> tuple[dict, bool]:
    from dataclasses import asdict, fields

    from ..data.dataset import DatasetConfig

    names = tuple(f.name for f in fields(DatasetConfig)) + ("gt_lines",)
    c.table("dataset", t, names)
    gt_lines = c.boolean("dataset.gt_lines", t.get("gt_lines", True))
    kw = {k: v for k, v in t.items() if k != "gt_lines"}
    for k, v in kw.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            c.fail(f"dataset.{k}", f"expected a number, got {_shown(v)}")
    cfg = c.wrap("dataset", lambda: DatasetConfig(**kw).validate())
    return asdict(cfg), gt_lines


def _fit(c: _Check, t: dict):
    from ..fit.config import PRESETS, FitConfig, _FIELD_TYPES, preset

    c.table("fit", t, ("preset", "seed", "hide_lights") + tuple(k for k in _FIELD_TYPES if k != "preset"))
    name = c.string("fit.preset", t.get("preset", "fast"))
    if name not in PRESETS:
        c.fail("fit.preset", f"expected one of {', '.join(PRESETS)}, got {name!r}")
    seed = c.integer("fit.seed", t.get("seed", 0), 0)
    hide = c.boolean("fit.hide_lights", t.get("hide_lights", False))
    fields = {k: v for k, v in t.items() if k not in ("preset", "seed", "hide_lights")}
    cfg = c.wrap("fit", FitConfig.from_dict, fields, base=preset(name))
    c.wrap("fit", cfg.validate)
    if sum(cfg.iterations) + cfg.refine_iterations <= 0:
        c.fail("fit.iterations", "the fit has no iterations at all")
    return cfg.to_dict(), seed, hide


def _resources(c: _Check, t: dict) -> dict:
    c.table("resources", t, tuple(DEFAULT_RESOURCES))
    out = {}
    for kind, (cpus, mem) in DEFAULT_RESOURCES.items():
        r = c.table(f"resources.{kind}", t.get(kind, {}), ("num_cpus", "num_gpus", "memory_mb"))
        out[kind] = {"num_cpus": c.integer(f"resources.{kind}.num_cpus", r.get("num_cpus", cpus), 1, 1024),
                     "num_gpus": c.integer(f"resources.{kind}.num_gpus", r.get("num_gpus", 0), 0, 64),
                     "memory_mb": c.integer(f"resources.{kind}.memory_mb", r.get("memory_mb", mem), 1, 1 << 24)}
    return out


def load_job(path, out=None) -> Job:
    """Read and check a job file.

    Parameters
    ----------
    path : path
        The TOML job file.
    out : path, optional
        Output folder overriding the file's ``job.out`` (relative to the current directory).

    Returns
    -------
    Job

    Raises
    ------
    JobError
        Unreadable or invalid TOML, an unknown key, a bad value, a missing
        input or too many units; the message names the file and the key.
    """
    p = Path(path)
    c = _Check(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        c.fail("", "no such job file")
    except (OSError, UnicodeDecodeError) as e:
        c.fail("", f"cannot be read ({getattr(e, 'strerror', None) or type(e).__name__})")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        c.fail("", f"not valid TOML ({str(e).splitlines()[0]})")
    c.table("", doc, _TOP)
    base = p.resolve().parent
    j = c.table("job", doc.get("job", {}), _JOB)
    name = c.name("job.name", j.get("name", re.sub(r"[^A-Za-z0-9_.-]", "_", p.stem) or "job"))
    if out is not None:
        out_dir = Path(os.path.abspath(out))
    elif "out" in j:
        out_dir = _relative(base, c.string("job.out", j["out"]))
    else:
        out_dir = Path(os.path.abspath(DEFAULT_OUT.format(stem=p.stem)))
    retries = c.integer("job.retries", j.get("retries", 1), 0, MAX_RETRIES)
    sheet_view = c.integer("job.sheet_view", j.get("sheet_view", 0), 0)
    sources = _sources(c, doc, base)
    dataset, gt_lines = _dataset(c, doc.get("dataset", {}))
    fit, seed, hide = _fit(c, doc.get("fit", {}))
    render = c.table("render", doc.get("render", {}), _RENDER)
    defaults = _render_settings(c, "render", render, {})
    renders = _styles(c, doc, defaults)
    job = Job(path=p.resolve(), name=name, out=out_dir, sources=sources, renders=renders, dataset=dataset,
              gt_lines=gt_lines, fit=fit, fit_seed=seed, hide_lights=hide,
              resources=_resources(c, doc.get("resources", {})), retries=retries, sheet_view=sheet_view)
    if len({s.column for s in renders}) != len(renders):
        c.fail("styles", "two render sets have the same label (name the style entries apart)")
    if job.n_units > MAX_UNITS:
        c.fail("", f"at most {MAX_UNITS} units, got {job.n_units} (sources x render sets)")
    return job
