"""Running a checked :class:`~npr_mi.batch.job.Job` on Ray: units, dependencies, retries, report, sheet."""
from __future__ import annotations

import json
import os
import re
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field as dc_field
from pathlib import Path

from .job import Job, JobError

#: Exit status of ``npr-mi batch`` when a unit failed (or was not run because one it needs failed).
EXIT_FAILED = 1
#: Object store of a local Ray instance (bytes): units pass paths and keys, never arrays.
OBJECT_STORE_BYTES = 100 * 1024 * 1024
REPORT = "batch.json"
SHEET = "sheet.png"


@dataclass
class Unit:
    """One Ray task of the batch and what became of it."""

    id: str
    kind: str
    source: str
    needs: list
    resources: dict
    column: str | None = None
    ref: object = None
    result: dict | None = None
    error: str | None = None
    traceback: str | None = None
    status: str = "pending"
    attempts: list = dc_field(default_factory=list)


# -------------------------------------------------------------------- Ray ---
def machine_cpus() -> int:
    """CPUs this process may use (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def start_ray(address: str | None = None, num_cpus: int | None = None) -> dict:
    """Connect to Ray: the instance this process already has, a cluster, or a new local instance.

    Parameters
    ----------
    address : str, optional
        A cluster (``host:port``, ``ray://...``); default ``$RAY_ADDRESS``; neither: a
        local instance of ``num_cpus`` CPUs (default :func:`machine_cpus`), no dashboard,
        a small object store.

    Returns
    -------
    dict
        ``address`` (``local`` or the cluster's), ``owned`` (this call started Ray:
        :func:`stop_ray` shuts it down), ``start_s``, ``session_dir``, ``cpus``.
    """
    import logging

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    t0 = time.perf_counter()
    owned = not ray.is_initialized()
    label = "--address" if address else "RAY_ADDRESS"
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address == "local":
        address = None
    if owned and address:
        _check_reachable(address, label)
    if owned:
        kw = dict(logging_level=logging.WARNING, log_to_driver=False)
        try:
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(address="local", num_cpus=int(num_cpus or machine_cpus()), include_dashboard=False,
                         object_store_memory=OBJECT_STORE_BYTES, **kw)
        except (ConnectionError, ValueError, RuntimeError) as e:
            where = f"{label} {address}" if address else "Ray"
            raise ValueError(f"{where}: cannot start or reach Ray ({str(e).splitlines()[0] if str(e) else e})") \
                from None
    ctx = ray.get_runtime_context()
    try:
        session = ray._private.worker.global_worker.node.get_session_dir_path()
    except AttributeError:  # a client connection (ray://) has no local node
        session = None
    return {"address": address or "local", "owned": owned, "start_s": time.perf_counter() - t0,
            "session_dir": session, "cpus": ray.cluster_resources().get("CPU", 0.0),
            "job_id": ctx.get_job_id()}


def _check_reachable(address: str, label: str = "--address", timeout_s: float = 5.0) -> None:
    """Raise ``ValueError`` naming ``label`` and ``address`` when nothing answers there (Ray would wait)."""
    import socket

    if address == "auto":
        return
    rest = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = rest.rstrip("/").rpartition(":")
    if not sep:
        host, port = rest, "10001" if address.startswith("ray://") else "6379"
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except ValueError:
        raise ValueError(f"{label} {address}: expected HOST:PORT or ray://HOST:PORT") from None
    except OSError as e:
        raise ValueError(f"{label} {address}: no Ray cluster answers there "
                         f"({e.strerror or type(e).__name__})") from None


def stop_ray(info: dict) -> None:
    """Shut Ray down when :func:`start_ray` started it (else leave the caller's instance running)."""
    import ray

    if info.get("owned") and ray.is_initialized():
        ray.shutdown()


def check_resources(job: Job) -> None:
    """Raise :class:`JobError` when a unit asks for more CPUs or memory than any live Ray node has."""
    import ray

    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    cpus = max((n.get("CPU", 0.0) for n in nodes), default=0.0)
    mem = max((n.get("memory", 0.0) for n in nodes), default=0.0) / 2 ** 20
    gpus = max((n.get("GPU", 0.0) for n in nodes), default=0.0)
    for kind, r in job.resources.items():
        if r["num_gpus"] > gpus:
            raise JobError(f"{job.path}: resources.{kind}.num_gpus: {r['num_gpus']}, but the largest Ray node "
                           f"has {gpus:g} GPUs")
        if r["num_cpus"] > cpus:
            raise JobError(f"{job.path}: resources.{kind}.num_cpus: {r['num_cpus']}, but the largest Ray node "
                           f"has {cpus:g} CPUs")
        if r["memory_mb"] > mem:
            raise JobError(f"{job.path}: resources.{kind}.memory_mb: {r['memory_mb']}, but the largest Ray node "
                           f"has {mem:.0f} MiB for tasks")


# ------------------------------------------------------------------ units ---
def _slug(unit_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=,@-]+", "_", unit_id.replace("/", "__"))


def _submit(job: Job, variant: str, logs: Path) -> list[Unit]:
    """Submit every unit of ``job`` (a fit gets its dataset's object reference, a render set its fit's)."""
    import ray

    from . import tasks

    remote = {k: ray.remote(f) for k, f in (("dataset", tasks.dataset_unit), ("fit", tasks.fit_unit),
                                            ("render", tasks.render_unit))}
    units = []

    def submit(unit: Unit, *args):
        r = unit.resources
        ctx = {"unit": unit.id, "log": str(logs / (_slug(unit.id) + ".jsonl")), "variant": variant,
               "threads": r["num_cpus"]}
        unit.ref = remote[unit.kind].options(
            num_cpus=r["num_cpus"], num_gpus=r["num_gpus"], memory=r["memory_mb"] * 2 ** 20,
            max_retries=job.retries, retry_exceptions=job.retries > 0, name=f"npr-mi {unit.id}").remote(ctx, *args)
        units.append(unit)
        return unit.ref

    for s in job.sources:
        root = job.out / s.name
        res = job.resources
        if s.kind == "scene":
            ds = Unit(f"{s.name}/dataset", "dataset", s.name, [], res["dataset"])
            dataset = submit(ds, str(s.path), str(root), job.dataset, job.gt_lines)
            needs = [ds.id]
        else:
            dataset, needs = {"path": str(s.path)}, []
        ft = Unit(f"{s.name}/fit", "fit", s.name, needs, res["fit"])
        fit = submit(ft, dataset, str(root), job.fit, job.fit_seed, job.hide_lights)
        for spec in job.renders:
            u = Unit(f"{s.name}/{spec.column}", "render", s.name, [ft.id], res["render"], column=spec.column)
            submit(u, fit, str(root / "render" / spec.column), spec.to_dict())
    return units


def _gather(units: list[Unit], quiet_errors: bool = False) -> None:
    """Wait for every unit, as they finish, with a progress bar; record results and errors."""
    import ray

    from ..utils import progress

    by_ref = {u.ref: u for u in units}
    pending = list(by_ref)
    failed = 0
    with progress(total=len(units), desc="batch", unit="unit") as bar:
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in done:
                u = by_ref[ref]
                try:
                    u.result, u.status = ray.get(ref), "ok"
                except ray.exceptions.RayTaskError as e:
                    cause = getattr(e, "cause", None) or e
                    u.status, u.error = "failed", _one_line(cause)
                    u.traceback = str(e)[-4000:]
                except ray.exceptions.RayError as e:  # a worker that died, a cancelled task, out of memory
                    u.status, u.error = "failed", _one_line(e)
                failed += u.status != "ok"
                bar.set_postfix_str(f"{u.id} {u.status}" + (f", {failed} failed" if failed else ""), refresh=False)
                bar.update(1)


def _one_line(e: BaseException) -> str:
    lines = [ln for ln in str(e).splitlines() if ln.strip()]
    return f"{type(e).__name__}: {lines[0].strip()}" if lines else type(e).__name__


def _read_attempts(log: Path) -> list[dict]:
    """The attempts in a unit's log: one dict per start, with ``seconds`` and ``error`` of its end."""
    out = []
    try:
        lines = log.read_text(encoding="utf-8").splitlines()
    except OSError:
        return out
    for ln in lines:
        try:
            rec = json.loads(ln)
        except ValueError:
            continue
        if rec.get("event") == "start":
            out.append({"pid": rec.get("pid"), "host": rec.get("host"), "variant": None, "threads": None,
                        "seconds": None, "cpu_seconds": None, "error": None})
        elif rec.get("event") == "setup" and out:
            out[-1].update(variant=rec.get("variant"), threads=rec.get("threads"))
        elif rec.get("event") == "end" and out:
            out[-1].update(seconds=rec.get("seconds"), cpu_seconds=rec.get("cpu_seconds"), error=rec.get("error"))
    return out


def _classify(units: list[Unit], logs: Path) -> None:
    """Attempts from the logs; a unit whose input unit failed is ``skipped`` (it never ran)."""
    status = {}
    for u in units:  # submission order: a unit comes after those it needs
        u.attempts = _read_attempts(logs / (_slug(u.id) + ".jsonl"))
        bad = [n for n in u.needs if status.get(n) != "ok"]
        if u.status != "ok" and bad:
            u.status, u.error, u.traceback = "skipped", f"not run: {bad[0]} failed", None
        status[u.id] = u.status


# ----------------------------------------------------------------- report ---
def _rel(p, root: Path) -> str:
    return Path(os.path.relpath(p, root)).as_posix()


def _unit_record(u: Unit, root: Path) -> dict:
    r = u.result or {}
    last = u.attempts[-1]["seconds"] if u.attempts else None
    return {"id": u.id, "kind": u.kind, "source": u.source, "column": u.column, "status": u.status,
            "reused": bool(r.get("reused", False)), "attempts": len(u.attempts),
            "seconds": r.get("seconds", last), "attempt_seconds": [a["seconds"] for a in u.attempts],
            "cpu_seconds": sum(a["cpu_seconds"] or 0.0 for a in u.attempts),
            "outputs": [_rel(p, root) for p in r.get("outputs", [])], "key": r.get("key"),
            "needs": u.needs, "resources": u.resources, "error": u.error, "traceback": u.traceback,
            "worker": {k: u.attempts[-1][k] for k in ("host", "pid", "variant", "threads")} if u.attempts else None}


def _sheet_rows(job: Job, units: list[Unit]) -> list:
    """Rows of the contact sheet, per source: one of the unswept style entries, then per swept
    entry one row per value of all but its last sweep key (a 2-D sweep is a grid)."""
    renders = {(u.source, u.column): u for u in units if u.kind == "render"}
    rows = []
    for src in job.sources:
        groups: dict = {}
        for spec in job.renders:
            head = tuple(spec.point.items())[:-1]
            groups.setdefault((spec.group, head) if spec.point else (-1, ()), []).append(spec)
        for g, head in sorted(groups, key=lambda g: (g[0] != -1, g[0])):
            cells = []
            for spec in groups[(g, head)]:
                u = renders[(src.name, spec.column)]
                imgs = (u.result or {}).get("images") or []
                png = imgs[min(job.sheet_view, len(imgs) - 1)] if imgs else None
                last = list(spec.point.items())[-1:]
                note = {"ok": None, "skipped": "not run"}.get(u.status, u.status)
                cells.append((spec.label + "".join(f"\n{k}={v}" for k, v in last), png, note))
            rows.append((src.name + "".join(f"\n{k}={v}" for k, v in head), cells))
    return rows


def _report(job: Job, out: Path, units: list, info: dict, variant: str, t0: float, log) -> dict:
    """Write the contact sheet and ``batch.json``; return the report."""
    from ..utils import write_json
    from .sheet import contact_sheet

    for u in units:
        if u.status == "failed":
            log(f"{u.id} failed after {len(u.attempts)} attempt(s): {u.error}")
    counts = {k: sum(u.status == k for u in units) for k in ("ok", "failed", "skipped")}
    counts["reused"] = sum(bool((u.result or {}).get("reused")) for u in units)
    sheet = contact_sheet(_sheet_rows(job, units), out / SHEET, title=job.name)
    report = {"job": str(job.path), "name": job.name, "out": str(out), "variant": variant,
              "ray": {k: info[k] for k in ("address", "owned", "start_s", "cpus", "session_dir")},
              "counts": counts, "exit_status": EXIT_FAILED if counts["failed"] + counts["skipped"] else 0,
              "sheet": _rel(sheet, out), "units": [_unit_record(u, out) for u in units],
              "seconds": time.perf_counter() - t0}
    write_json(out / REPORT, report)
    return report


def run_batch(job: Job, address: str | None = None, log=None) -> dict:
    """Run every unit of ``job`` on Ray; write ``batch.json`` and ``sheet.png`` into ``job.out``.

    Parameters
    ----------
    job : Job
        From :func:`npr_mi.batch.job.load_job`.
    address : str, optional
        Ray cluster (default ``$RAY_ADDRESS``, else a local instance); an
        instance this process already started is used as it is.
    log : callable, optional
        Receives one line per failed unit (default: stderr).

    Returns
    -------
    dict
        The report written to ``batch.json`` (``units``: one record per unit
        with ``status`` ``ok``/``failed``/``skipped``, ``attempts``, ``seconds``,
        ``outputs``, ``error``; ``counts``; ``ray``; ``exit_status``).
    """
    import mitsuba as mi

    from ..utils import check_output, output_lock, remove_stale_temporaries, temp_prefix

    log = log or (lambda msg: print(f"npr-mi: {msg}", file=sys.stderr, flush=True))
    inputs = [("JOB", job.path)] + [("SCENE" if s.kind == "scene" else "DATASET", s.path) for s in job.sources]
    out = check_output(job.out, "--out", inputs, folder=True)
    t0 = time.perf_counter()
    variant = mi.variant()
    if variant is None:
        raise ValueError("variant: no Mitsuba variant is selected (see --variant)")
    info = start_ray(address)
    try:
        check_resources(job)
        out.mkdir(parents=True, exist_ok=True)
        with output_lock(out / REPORT, "--out"):
            remove_stale_temporaries(out / "attempts", say=False)
            logs = Path(tempfile.mkdtemp(prefix=temp_prefix(out / "attempts"), dir=out))
            try:
                units = _submit(job, variant, logs)
                _gather(units)
                _classify(units, logs)
            finally:
                shutil.rmtree(logs, ignore_errors=True)
                stop_ray(info)
            report = _report(job, out, units, info, variant, t0, log)
    finally:
        stop_ray(info)
    return report


def cli_batch(job_path, address: str | None = None, out=None) -> int:
    """``npr-mi batch JOB.toml [--address ADDR] [--out DIR]``: check, run, report; the exit status.

    0 when every unit succeeded, :data:`EXIT_FAILED` when any failed (every
    other output is still written); a bad job file raises :class:`JobError`
    (the command line prints it as one line, exit status 2) before anything
    is written or Ray is started.
    """
    from .job import load_job

    job = load_job(job_path, out=out)
    report = run_batch(job, address=address)
    c = report["counts"]
    print(f"wrote {job.out / REPORT} and {job.out / SHEET}: {c['ok']} unit(s) ok ({c['reused']} reused), "
          f"{c['failed']} failed, {c['skipped']} not run")
    return report["exit_status"]
