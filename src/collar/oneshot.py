"""``collar run``: load, build, work, export, in one command (the main job; ``make demo`` uses it)."""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import psycopg

from collar.api import run_error, wait
from collar.borders import read_geojson
from collar.db import runs as q
from collar.db.borders import detect_and_store, load_borders_file
from collar.db.connect import connect, resolve_dsn
from collar.db.layers import run_layer_names
from collar.db.meshes import load_mesh, model_info
from collar.db.results import fetch_transition, run_row, transition_mesh
from collar.db.versions import applied_versions_of
from collar.detect import DetectParams
from collar.errors import CollarError, InputError, RunFailedError
from collar.names import check_name
from collar.ply import read_ply, write_ply
from collar.report_html import write_report_html
from collar.tolerance import DEFAULT, Tolerance
from collar.worker import assemble_integrated, process_run, worker_name

log = logging.getLogger(__name__)

#: seconds between two plain progress lines of one step (logs in a non-terminal)
PLAIN_EVERY_S = 2.0


@contextlib.contextmanager
def _progress_display() -> Iterator:
    """A rich progress bar per step on a terminal; plain log lines otherwise.

    The plain lines say the fraction of the step done: at most one per ``PLAIN_EVERY_S`` per
    step and only when it advanced, plus the end of a step that printed any; a step quicker
    than that prints nothing (a failing command then still says its error in one line), and a
    fraction reported again (the worker repeats the last one every second) prints nothing."""
    if not sys.stderr.isatty():
        started: dict[str, float] = {}
        last: dict[str, tuple[float, float]] = {}  # step -> (time, fraction) of its last line

        def plain(step: str, frac: float) -> None:
            now = time.monotonic()
            t0 = started.setdefault(step, now)
            t_last, f_last = last.get(step, (t0, -1.0))
            done_after_lines = frac >= 1.0 and step in last and f_last < 1.0
            if done_after_lines or (now - t_last >= PLAIN_EVERY_S and frac > f_last):
                last[step] = (now, frac)
                log.info("%s %.0f%%", step, 100 * min(frac, 1.0))

        yield plain
        return
    from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description:>12}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), transient=False) as bar:
        tasks: dict[str, TaskID] = {}

        def show(step: str, frac: float) -> None:
            for name, tid in tasks.items():
                if name != step:
                    bar.update(tid, completed=100)
            if step not in tasks:
                tasks[step] = bar.add_task(step, total=100)
            bar.update(tasks[step], completed=100 * frac)

        yield show
        for tid in tasks.values():
            bar.update(tid, completed=100)


#: the same display for other commands with a long wait (``collar load``)
progress_display = _progress_display


@dataclass(frozen=True)
class AutoBorders:
    """``--borders auto`` / ``--inner-from-table``: borders detected from the data (border set ``auto``)."""

    params: DetectParams
    inner_from_table: str | None = None
    ids: list[str] | None = None


def one_shot(*, hr_file: Path, lr_file: Path | None, borders_file: Path | AutoBorders, out_dir: Path, srid: int = 0,
             hr_name: str | None = None, lr_name: str | None = None, weight: str = "spline",
             eps_strategy: str = "none", eps_max: float | None = None, sigma_h: float | None = None,
             density_floor: bool = False, dsn: str | None = None, data_dir: Path | None = None,
             tol: Tolerance = DEFAULT, lr_model: str | None = None, apply: bool = False) -> str:
    """Run the whole job; returns a one-paragraph summary. Writes transition.ply, integrated.ply, report.json.

    ``lr_model`` names a terrain already in the database instead of ``lr_file`` (it is not
    replaced); with ``apply`` the result becomes that terrain's next version.
    """
    if (lr_file is None) == (lr_model is None):
        raise InputError("give either an LR file or the name of a loaded LR model",
                         hint="collar run --lr TERRAIN.ply ... or --lr-model dtm (a terrain loaded with collar load lr)")
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir} is a file, not a folder", hint="give a folder for the results")
    hr_name = check_name("HR model", hr_name or Path(hr_file).stem)
    lr_name = check_name("LR model", lr_model or lr_name or Path(str(lr_file)).stem)

    # everything that can be checked without the database first
    t = time.perf_counter()
    hr = read_ply(hr_file)
    lr = read_ply(lr_file) if lr_file is not None else None
    if not isinstance(borders_file, AutoBorders):
        read_geojson(borders_file, tol)
    timings["read_ply_s"] = time.perf_counter() - t
    url = resolve_dsn(dsn, data_dir=data_dir)
    conn = connect(url)
    _refuse_replacing_an_applied_scan(conn, hr_name)  # before the try: its clean-up would drop that scan
    try:
        t = time.perf_counter()
        if lr is None and not srid:  # the HR scan is in the terrain's coordinate system
            srid = model_info(conn, "lr", lr_name).srid
        with _progress_display() as show:
            load_mesh(conn, "hr", hr, hr_name, srid=srid, source_file=str(hr_file), replace=True, cascade=True,
                      progress=lambda f: show("load HR", f))
            if lr is not None:
                load_mesh(conn, "lr", lr, lr_name, srid=srid, source_file=str(lr_file), replace=True, cascade=True,
                          progress=lambda f: show("load LR", f))
        timings["load_s"] = time.perf_counter() - t
        t = time.perf_counter()
        border_set = "default"
        if isinstance(borders_file, AutoBorders):
            border_set = "auto"
            detect_and_store(conn, hr_name, lr_name, border_set=border_set, params=borders_file.params,
                             inner_from_table=borders_file.inner_from_table, ids=borders_file.ids)
        else:
            load_borders_file(conn, hr_name, borders_file, replace=True, tol=tol)
        timings["borders_s"] = time.perf_counter() - t

        t = time.perf_counter()
        run_id = q.build_transition(conn, hr_name, lr_name, border_set=border_set, weight=weight,
                                    eps_strategy=eps_strategy, eps_max=eps_max, sigma_h=sigma_h,
                                    density_floor=density_floor, apply=apply)
        timings["queue_s"] = time.perf_counter() - t
    except CollarError:
        # one command, one outcome: what it loaded does not stay behind (a terrain named with
        # --lr-model was not loaded by it and stays)
        _drop_loaded(conn, [("hr", hr_name)] + ([("lr", lr_name)] if lr is not None else []))
        raise
    log.info("queued run %s", run_id)

    out_dir.mkdir(parents=True, exist_ok=True)
    name = worker_name()
    run = q.claim(conn, name, run_id)
    t = time.perf_counter()
    if run is not None:  # nobody else took it: work it here
        with _progress_display() as show:
            process_run(url, run, name, progress=show, curve_png=out_dir / "simplification_curve.png")
    else:
        _wait(conn, run_id)
    timings["worker_s"] = time.perf_counter() - t
    row = run_row(conn, run_id)
    if row is None:
        raise RunFailedError(f"run {run_id} was deleted while it ran")
    if row["status"] != "done":
        raise run_error(row)

    t = time.perf_counter()
    vertices, faces = fetch_transition(conn, run_id)
    write_ply(out_dir / "transition.ply", transition_mesh(vertices, faces), comments=[f"collar run {run_id}"])
    # the meshes this process already holds are not read back from the database
    integrated, *_ = assemble_integrated(conn, q.Run.from_row(row), vertices, faces, lr_scope="all",
                                         hr_mesh=hr, lr_mesh=lr)
    del hr, lr
    integrated.vertex_data.clear()
    write_ply(out_dir / "integrated.ply", integrated, comments=[f"collar run {run_id}", "part: 0 LR, 1 transition, 2 HR"])
    timings["export_s"] = time.perf_counter() - t
    t = time.perf_counter()
    pictures = _pictures(out_dir, integrated, vertices, faces)
    timings["pictures_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t_start

    report = dict(row["report"] or {})
    report["integrated"] = _part_counts(integrated)
    report["layers"] = run_layer_names(conn, run_id)
    report["command_timings"] = timings
    report["files"] = {"transition": "transition.ply", "integrated": "integrated.ply", **pictures}
    borders_in = (("auto" if borders_file.inner_from_table is None else f"footprints {borders_file.inner_from_table}")
                  if isinstance(borders_file, AutoBorders) else str(borders_file))
    report["inputs"] = {"hr": str(hr_file), "lr": str(lr_file) if lr_file else f"model {lr_model}",
                        "borders": borders_in, "srid": srid}
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, default=str))
    write_report_html(out_dir, report)
    passed = sum(1 for c in report.get("checks", []) if c.get("passed") is True)
    failed = [c["name"] for c in report.get("checks", []) if c.get("passed") is False]
    return (f"run {run_id}: {len(faces)} transition faces, {len(vertices['x'])} vertices; "
            f"integrated model {integrated.n_faces} faces; checks passed {passed}"
            + (f", FAILED: {', '.join(failed)}" if failed else "")
            + (f"; applied to {lr_name} as version {row['counts']['applied_version']}" if apply else "")
            + f"; wrote {out_dir}/")


def _pictures(out_dir: Path, integrated, vertices: dict, faces) -> dict[str, str]:
    """Plan view, d_n map and density plot next to the PLYs (names relative to out_dir)."""
    import numpy as np

    from collar.plots import plot_d_n, plot_density, plot_plan, plot_relief

    xyz = np.column_stack([vertices["x"], vertices["y"], vertices["z"]])
    plot_plan(integrated, out_dir / "view.png")
    plot_d_n(xyz, faces, vertices["d_n"], out_dir / "d_n.png")
    plot_density(xyz, faces, vertices["d_n"], out_dir / "density.png")
    plot_relief(integrated, out_dir / "relief.png")
    files = {"relief": "relief.png", "view": "view.png", "d_n_map": "d_n.png", "density": "density.png"}
    if (out_dir / "simplification_curve.png").exists():
        files["simplification_curve"] = "simplification_curve.png"
    return files


def _refuse_replacing_an_applied_scan(conn: psycopg.Connection, hr_name: str) -> None:
    """``collar run`` replaces the HR model of the scan's name (cascade: with its runs). One whose run
    is in a terrain as a version must stay: the next scan of a survey is often another hr.ply."""
    applied = applied_versions_of(conn, hr_name)
    if applied:
        conn.close()
        lr, version, run_id = applied[-1]
        raise InputError(f"HR model {hr_name!r} is in terrain {lr} as version {version} (run {run_id}); loading this "
                         f"scan under the same name would replace it and delete that run",
                         hint="name the scan: collar run --hr-name NAME ... (the default name is the file's stem)")


def _drop_loaded(conn, models: list[tuple[str, str]]) -> None:
    """Drop the models this command loaded (with any borders), after a failure before its run."""
    conn.rollback()
    for kind, name in models:
        if conn.execute(f"SELECT 1 FROM {kind}_model.models WHERE name = %s", (name,)).fetchone():
            conn.execute("SELECT model.drop_model(%s, %s, cascade => true)", (kind, name))
    conn.commit()


def _part_counts(integrated) -> dict[str, int]:
    """Faces of the integrated model per part, as assembled here (the layers must show as many)."""
    import numpy as np

    from collar.gis.styles import PART_NAMES

    part = np.asarray(integrated.face_data["part"])
    return {"faces": int(len(part)), **{f"{name}_faces": int((part == code).sum()) for code, name in PART_NAMES.items()}}


def _wait(conn, run_id: int, timeout_s: float = 3600.0) -> None:
    """Another worker claimed the run: wait for it (raises as the run failed, see collar.api.wait)."""
    wait(conn, run_id, timeout=timeout_s)


def demo(out_dir: Path, *, dsn: str | None = None, data_dir: Path | None = None) -> str:
    """The main job on the bundled real sample (see ``src/collar/samples/minnesota/README.md``)."""
    from collar.samples import bundled_sample_dir

    folder = bundled_sample_dir()
    meta = json.loads((folder / "case.json").read_text()) if (folder / "case.json").exists() else {}
    srid = int(meta.get("srid", 26915))
    return one_shot(hr_file=folder / "hr.ply", lr_file=folder / "lr.ply", borders_file=folder / "borders.geojson",
                    out_dir=out_dir, srid=srid, hr_name="demo_hr", lr_name="demo_lr",
                    eps_strategy="curve", dsn=dsn, data_dir=data_dir)
