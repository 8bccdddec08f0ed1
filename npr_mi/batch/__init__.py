"""Batch work on Ray: ``npr-mi batch JOB.toml [--address ADDR] [--out DIR]``.

A job file (TOML) lists *sources* — Mitsuba XML scenes or existing dataset
folders — and *style entries*, each optionally swept over a grid of
parameters.  Every source gets a dataset (scenes only), a fit, and one
*render set* per style entry and sweep point; each of these *units* is one
Ray task with its own CPUs and memory, started when the unit it needs is
done (a fit gets its dataset task's object reference, a render set its
fit's).  Datasets and fits are cached by content (:mod:`npr_mi.pipeline`,
as ``make demo``), render sets by the fit's key and every render setting:
running a job again only redoes what changed.

Results: ``OUT/batch.json`` (per unit: ``status`` ok / failed / skipped,
``attempts``, ``seconds``, ``cpu_seconds``, ``outputs``, ``error``, and the
worker's variant and thread count) and ``OUT/sheet.png`` (a contact sheet of
the first view of every render set, labelled: per source one row of the
unswept style entries, then for each swept entry one row per value of all
but its last sweep key — a two-key sweep is a grid; a grey panel says
``failed`` or ``not run``).  A unit that raises is retried (``job.retries``
times, default once); a unit that still fails is reported with its error and
its dependents are ``skipped``, while every other unit runs to the end.
Exit status: 0 when every unit succeeded, 1
(:data:`~npr_mi.batch.run.EXIT_FAILED`) when any failed or was skipped (all
other outputs written), 2 for a bad job file or argument (one line ``npr-mi:
error: JOB.toml: key: ...``, before anything is written; the job file is
checked before Ray starts, the resources it asks for against the cluster's
nodes once connected), 130 on Ctrl-C.

Ray: a new local instance by default (all CPUs of this machine, no
dashboard, a 100 MiB object store, shut down at the end); ``--address`` or
``RAY_ADDRESS`` names a cluster, whose nodes must see the same file system
paths (inputs and ``OUT``) and have npr-mi installed.  Every task selects the
driver's Mitsuba variant and runs Dr.Jit with as many threads as the CPUs
it holds.

Job file
--------
Relative paths are relative to the job file's folder.  Every table and key
is optional unless marked; an unknown key or a bad value is an error.

``[job]``
    ``name`` (default: the file's stem), ``out`` (output folder; default
    ``out/batch/<stem>`` under the current directory; ``--out`` overrides it),
    ``retries`` (0–5, default 1), ``sheet_view`` (which view of each render
    set the sheet shows, default 0).
``scenes = [...]``, ``datasets = [...]`` (at least one source in all)
    Paths, or tables ``{path = "...", name = "..."}``; ``name`` (default:
    the scene's stem, or the dataset folder's name — its parent's for a
    folder called ``dataset``) names the source's output folder ``OUT/<name>/``.
``[dataset]``
    :class:`~npr_mi.data.dataset.DatasetConfig` fields (``views``,
    ``test_views``, ``res``, ``spp``, ``seed``, ``max_depth``, ``radius``,
    ``fov_deg``, ``elevation_deg``, ``crease_deg``) and ``gt_lines`` (render
    the ground-truth line maps, default true).
``[fit]``
    ``preset`` (default ``fast``), ``seed``, ``hide_lights``, and any
    :class:`~npr_mi.fit.config.FitConfig` field overriding the preset
    (``iterations = [100, 100]``, ``weights = {alpha = 2.0}``, ...).
``[render]``
    Defaults of every style entry: ``views`` (``test`` — default — or
    ``orbit:N``), ``res``, ``light`` (``dataset`` — default: the dataset's
    first directional or point light, else the headlight —, ``headlight``,
    ``fitted``, ``dir:x,y,z``, ``point:x,y,z``), ``background`` (``[r, g, b]``
    or ``"r,g,b"``), ``spp``, ``line_weight`` (``[a, b]``), ``line_style``.
``[[styles]]`` (at least one)
    ``style`` (required: a style of :data:`npr_mi.stylize.STYLES`), ``name``
    (its label and folder name, default the style), ``params`` (the style's
    parameters, e.g. ``{preset = "paper", b = 0.5}``), ``edges``, ``creases``
    (as ``npr-mi render``), ``scan`` (:class:`~npr_mi.edges.scan.ScanConfig`
    fields), ``crease`` (:class:`~npr_mi.edges.creases.CreaseConfig` fields),
    any key of ``[render]``, and ``sweep``: a table of ``"params.NAME"``,
    ``"scan.NAME"``, ``"crease.NAME"`` or ``line_weight`` to lists of values;
    the entry is rendered at every point of their Cartesian product.
``[resources]``
    ``dataset``, ``fit``, ``render``: ``{num_cpus = 1, num_gpus = 0, memory_mb = 1024}``
    (defaults 1 CPU and no GPU each; 1024, 2048 and 1024 MiB) — what each task
    asks Ray for (``num_gpus = 1`` with ``--variant cuda_ad_rgb``).  A request no
    node of the cluster can meet is an error before anything runs.

Outputs under ``OUT``::

    batch.json  sheet.png
    <source>/dataset/  dataset.key.json  fit.npz  fit.key.json
    <source>/render/<label>[@name=value...]/  <style>_NNN.png  render.json  render.key.json

Examples: ``scenes/jobs/styles_grid.toml`` (scenes × four styles) and
``scenes/jobs/scan_sweep.toml`` (the scan's σ_min, and A_min × α_min).
"""
from __future__ import annotations

from .job import Job, JobError, RenderSpec, Source, load_job
from .run import EXIT_FAILED, cli_batch, run_batch, start_ray, stop_ray

__all__ = ["EXIT_FAILED", "Job", "JobError", "RenderSpec", "Source", "cli_batch", "load_job", "run_batch",
           "start_ray", "stop_ray"]
