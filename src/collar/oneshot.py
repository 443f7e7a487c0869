"""``collar run``: load, build, work, export, in one command (the main job; ``make demo`` uses it)."""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import threading
import time
from collections.abc import Callable, Iterator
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
from collar.integrate import Integration
from collar.memory import release_freed_memory
from collar.mesh import TriMesh
from collar.names import check_name
from collar.plots import view_window
from collar.ply import read_ply, write_ply
from collar.report_html import write_report_html
from collar.tolerance import DEFAULT, Tolerance
from collar.transition import TransitionResult
from collar.worker import plan_integrated, process_run, worker_name

log = logging.getLogger(__name__)

#: seconds between two plain progress lines of one step (logs in a non-terminal)
PLAIN_EVERY_S = 2.0


@contextlib.contextmanager
def progress_display() -> Iterator:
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



@dataclass(frozen=True)
class AutoBorders:
    """``--borders auto`` / ``--inner-from-table``: borders detected from the data (border set ``auto``)."""

    params: DetectParams
    inner_from_table: str | None = None
    ids: list[str] | None = None


@dataclass
class _Job:
    """What ``collar run`` was asked to do, checked (names, files) before the database is touched."""

    hr_file: Path
    lr_file: Path | None
    borders_file: Path | AutoBorders
    out_dir: Path
    hr_name: str
    lr_name: str
    lr_model: str | None
    srid: int
    tol: Tolerance


def one_shot(*, hr_file: Path, lr_file: Path | None, borders_file: Path | AutoBorders, out_dir: Path, srid: int = 0,
             hr_name: str | None = None, lr_name: str | None = None, weight: str = "spline",
             eps_strategy: str = "none", eps_max: float | None = None, sigma_h: float | None = None,
             density_floor: bool = False, dsn: str | None = None, data_dir: Path | None = None,
             tol: Tolerance = DEFAULT, lr_model: str | None = None, apply: bool = False) -> str:
    """Run the whole job; returns a one-paragraph summary. Writes transition.ply, integrated.ply, report.json.

    ``lr_model`` names a terrain already in the database instead of ``lr_file`` (it is not
    replaced); with ``apply`` the result becomes that terrain's next version.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    job = _check_job(hr_file, lr_file, borders_file, out_dir, hr_name, lr_name, lr_model, srid, tol)
    t = time.perf_counter()
    hr, lr = _read_inputs(job)
    timings["read_ply_s"] = time.perf_counter() - t
    url = resolve_dsn(dsn, data_dir=data_dir)
    conn = connect(url)
    params = dict(weight=weight, eps_strategy=eps_strategy, eps_max=eps_max, sigma_h=sigma_h,
                  density_floor=density_floor, apply=apply)
    run_id = _load_and_queue(conn, job, hr, lr, params, timings)
    log.info("queued run %s", run_id)
    job.out_dir.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    # a terrain named by --lr-model is read for integrated.ply while the worker writes
    terrain, read_terrain = q.read_terrain_aside(url) if lr is None else (None, None)
    warm = _WarmUp()
    try:
        row, worked = _work(conn, url, run_id, job.out_dir, hr, read_terrain, terrain, warm)
    except BaseException:
        if terrain is not None:  # its connection ends before the command's error does
            terrain.discard()
        raise
    timings["worker_s"] = time.perf_counter() - t
    release_freed_memory()  # what the checks and the fetch freed: the export's terrain comes on top
    # the layers' GiST indexes are built while this command exports (the worker left them when
    # it worked the run here; for a run worked elsewhere it built them, and this is a no-op)
    indexes = q.Aside(url, "layer-indexes")
    indexes.start(q.index_run_layers, run_id)
    warm.start()  # (when the run was worked elsewhere)

    try:
        t = time.perf_counter()
        vertices, faces = (worked[0].vertices, worked[0].faces) if worked is not None else fetch_transition(conn, run_id)
        zones = worked[1] if worked is not None else None
        del worked
        plan = _export(conn, row, job.out_dir, vertices, faces, hr=hr, lr=lr, terrain=terrain, zones=zones)
        del zones
        timings["export_s"] = time.perf_counter() - t
        # the plan holds what it needs of the inputs (the HR scan's faces are 48 MB at 1 M); the
        # pictures need four of the transition's eleven vertex columns
        del hr, lr
        vertices = {k: vertices[k] for k in ("x", "y", "z", "d_n")}
        release_freed_memory()  # the PLY write's chunks, before the window's gathers
        t = time.perf_counter()
        lo, hi = view_window(plan)
        near = plan.window_mesh(lo, hi)  # then the terrain can go
        counts = _part_counts(plan)
        del plan
        release_freed_memory()
        warm.join()
        pictures = _pictures(job.out_dir, near, vertices, faces, window=(*lo, *hi))
        timings["pictures_s"] = time.perf_counter() - t
    finally:
        _layer_indexes_built(indexes, run_id, timings)
    timings["total_s"] = time.perf_counter() - t_start
    # where integrated.ply's terrain came from: the --lr file, the terrain cache or the database
    lr_source = "file" if terrain is None else terrain.source
    report = _write_report(conn, job, row, counts, timings, pictures, lr_source)
    return _summary(report, row, run_id, len(faces), len(vertices["x"]), counts["faces"], job, apply)


def _layer_indexes_built(indexes: q.Aside, run_id: int, timings: dict[str, float]) -> None:
    """Wait for the layers' indexes; a failure is logged, not raised: the run is done and its
    layers open without them, only slower (``collar qgis`` builds what is missing)."""
    try:
        indexes.result()
    except (psycopg.Error, CollarError) as exc:
        log.warning("run %s: the spatial indexes of its layers were not built (%s); collar qgis %s builds them",
                    run_id, str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__, run_id)
    timings["layer_indexes_s"] = indexes.seconds


def _check_job(hr_file: Path, lr_file: Path | None, borders_file: Path | AutoBorders, out_dir: Path, hr_name: str | None,
               lr_name: str | None, lr_model: str | None, srid: int, tol: Tolerance) -> _Job:
    """The arguments, checked without the database: one terrain source, a folder, valid names."""
    if (lr_file is None) == (lr_model is None):
        raise InputError("give either an LR file or the name of a loaded LR model",
                         hint="collar run --lr TERRAIN.ply ... or --lr-model dtm (a terrain loaded with collar load lr)")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir} is a file, not a folder", hint="give a folder for the results")
    return _Job(hr_file=Path(hr_file), lr_file=lr_file, borders_file=borders_file, out_dir=out_dir,
                hr_name=check_name("HR model", hr_name or Path(hr_file).stem),
                lr_name=check_name("LR model", lr_model or lr_name or Path(str(lr_file)).stem),
                lr_model=lr_model, srid=srid, tol=tol)


def _read_inputs(job: _Job) -> tuple[TriMesh, TriMesh | None]:
    """The PLYs and the borders file, read (and so checked) before anything is loaded."""
    hr = read_ply(job.hr_file)
    lr = read_ply(job.lr_file) if job.lr_file is not None else None
    if not isinstance(job.borders_file, AutoBorders):
        read_geojson(job.borders_file, job.tol)
    return hr, lr


def _load_and_queue(conn, job: _Job, hr: TriMesh, lr: TriMesh | None, params: dict, timings: dict[str, float]) -> int:
    """Load the meshes and the borders, queue the run; on an error drop what this command loaded."""
    _refuse_replacing_an_applied_scan(conn, job.hr_name)  # before the try: its clean-up would drop that scan
    try:
        t = time.perf_counter()
        if lr is None and not job.srid:  # the HR scan is in the terrain's coordinate system
            job.srid = model_info(conn, "lr", job.lr_name).srid
        with progress_display() as show:
            load_mesh(conn, "hr", hr, job.hr_name, srid=job.srid, source_file=str(job.hr_file), replace=True,
                      cascade=True, progress=lambda f: show("load HR", f))
            if lr is not None:
                load_mesh(conn, "lr", lr, job.lr_name, srid=job.srid, source_file=str(job.lr_file), replace=True,
                          cascade=True, progress=lambda f: show("load LR", f))
        timings["load_s"] = time.perf_counter() - t
        t = time.perf_counter()
        border_set = _store_borders(conn, job, hr)
        timings["borders_s"] = time.perf_counter() - t
        t = time.perf_counter()
        run_id = q.build_transition(conn, job.hr_name, job.lr_name, border_set=border_set, **params)
        timings["queue_s"] = time.perf_counter() - t
        return run_id
    except CollarError:
        # one command, one outcome: what it loaded does not stay behind (a terrain named with
        # --lr-model was not loaded by it and stays)
        _drop_loaded(conn, [("hr", job.hr_name)] + ([("lr", job.lr_name)] if lr is not None else []))
        raise


def _store_borders(conn, job: _Job, hr: TriMesh) -> str:
    """The borders file, or the detection of ``--borders auto``; returns the border set's name."""
    b = job.borders_file
    if isinstance(b, AutoBorders):
        detect_and_store(conn, job.hr_name, job.lr_name, border_set="auto", params=b.params,
                         inner_from_table=b.inner_from_table, ids=b.ids)
        return "auto"
    load_borders_file(conn, job.hr_name, b, replace=True, tol=job.tol, hr_mesh=hr)
    return "default"


def _work(conn, url: str, run_id: int, out_dir: Path, hr: TriMesh, on_writing: Callable[[q.Run], None] | None = None,
          terrain: q.TerrainRead | None = None, warm: _WarmUp | None = None,
          ) -> tuple[dict, tuple[TransitionResult, q.RunZones] | None]:
    """Work the run here (or wait for the worker that took it); the finished row, and the result
    with the run's zones when it was worked here (so the export needs not read them back). ``on_writing``: called as the
    worker begins writing (starts the export's read of the whole terrain, which then overlaps the
    write; ``terrain``, when given, then reads the points once the write is done). ``warm``:
    started once the worker's compute child has been forked (its first progress message), so the
    pictures' warm-up overlaps the compute and the checks. The layers' indexes are left to the caller."""
    name = worker_name()
    run = q.claim(conn, name, run_id)
    kept: list[tuple[TransitionResult, q.RunZones]] = []
    if run is not None:  # nobody else took it: work it here
        with progress_display() as show:
            def shown(step: str, frac: float) -> None:
                show(step, frac)
                if warm is not None and step not in _BEFORE_THE_FORK:
                    warm.start()

            process_run(url, run, name, progress=shown, curve_png=out_dir / "simplification_curve.png", hr_mesh=hr,
                        on_written=lambda r, z: _written(r, z, kept, terrain), on_writing=on_writing,
                        layer_indexes=False)
    else:
        _wait(conn, run_id)
    row = run_row(conn, run_id)
    if row is None:
        raise RunFailedError(f"run {run_id} was deleted while it ran")
    if row["status"] != "done":
        raise run_error(row)
    return row, (kept[0] if kept else None)


def _written(result: TransitionResult, zones: q.RunZones, kept: list[tuple[TransitionResult, q.RunZones]],
             terrain: q.TerrainRead | None) -> None:
    """The worker wrote the run: keep its result and zones for the export, start the terrain's points."""
    kept.append((result, zones))
    if terrain is not None:
        terrain.start_points()


def _export(conn, row: dict, out_dir: Path, vertices: dict, faces, *, hr: TriMesh, lr: TriMesh | None,
            terrain: q.TerrainRead | None = None, zones: q.RunZones | None = None) -> Integration:
    """transition.ply, and integrated.ply streamed from the arrays this command holds (the HR
    scan, the transition and the run's zones as the checks read them, the LR when it came from
    ``--lr``; a terrain named by ``--lr-model`` from the terrain cache, or read once, with int32
    indices, by ``terrain`` while the run was written, or here when the run was worked
    elsewhere). Returns the integration plan, for the pictures.

    What it costs (bench/results.md, issue 7 note): at 1 M collar vertices in a 10 M-face
    terrain it writes 430 MB; the building is ~1 s, the rest is the write, which goes at the
    disk's speed when the machine's dirty-page pool is full (docs/performance.md)."""
    run_id = row["run_id"]
    write_ply(out_dir / "transition.ply", transition_mesh(vertices, faces), comments=[f"collar run {run_id}"])
    if terrain is not None and not terrain.started:  # the run was worked elsewhere: read it now
        terrain.start(q.Run.from_row(row))
    ahead = terrain.result() if terrain is not None else None
    plan, *_ = plan_integrated(conn, q.Run.from_row(row), vertices, faces, lr_scope="all", hr_mesh=hr, lr_mesh=lr,
                               lr_arrays=ahead, zones=zones)
    del ahead
    plan.write_ply(out_dir / "integrated.ply", comments=[f"collar run {run_id}", "part: 0 LR, 1 transition, 2 HR"])
    if terrain is not None:
        terrain.wait_cached()  # (a miss: the cache write ran beside the PLY write)
    return plan


def _write_report(conn, job: _Job, row: dict, counts: dict[str, int], timings: dict[str, float], pictures: dict,
                  lr_source: str) -> dict:
    """report.json and report.html next to the PLYs."""
    report = dict(row["report"] or {})
    report["integrated"] = counts
    report["layers"] = run_layer_names(conn, row["run_id"])
    report["command_timings"] = timings
    report["files"] = {"transition": "transition.ply", "integrated": "integrated.ply", **pictures}
    b = job.borders_file
    borders_in = ("auto" if b.inner_from_table is None else f"footprints {b.inner_from_table}") if isinstance(b, AutoBorders) \
        else str(b)
    report["inputs"] = {"hr": str(job.hr_file), "lr": str(job.lr_file) if job.lr_file else f"model {job.lr_model}",
                        "borders": borders_in, "srid": job.srid, "lr_read_from": lr_source}
    (job.out_dir / "report.json").write_text(json.dumps(report, indent=2, default=str))
    write_report_html(job.out_dir, report)
    return report


def _summary(report: dict, row: dict, run_id: int, n_faces: int, n_vertices: int, n_integrated: int, job: _Job,
             apply: bool) -> str:
    passed = sum(1 for c in report.get("checks", []) if c.get("passed") is True)
    failed = [c["name"] for c in report.get("checks", []) if c.get("passed") is False]
    return (f"run {run_id}: {n_faces} transition faces, {n_vertices} vertices; "
            f"integrated model {n_integrated} faces; checks passed {passed}"
            + (f", FAILED: {', '.join(failed)}" if failed else "")
            + (f"; applied to {job.lr_name} as version {row['counts']['applied_version']}" if apply else "")
            + f"; wrote {job.out_dir}/")


def _pictures(out_dir: Path, near: TriMesh, vertices: dict, faces,
              window: tuple[float, float, float, float] | None = None) -> dict[str, str]:
    """Plan view, relief, d_n map and density plot next to the PLYs (names relative to out_dir).

    The two views of the integrated model are drawn from ``near``, the part of it around the
    collar (:meth:`Integration.window_mesh`): they show the transition and the HR object plus
    a margin, and a 10 M-face terrain is not assembled for them. ``window``: their plan box
    (:func:`collar.plots.view_window`, which the caller has already), so the views need not
    find it again in the faces around the collar.
    """
    import numpy as np

    from collar.plots import plot_d_n, plot_density, plot_plan, plot_relief

    xyz = np.column_stack([vertices["x"], vertices["y"], vertices["z"]])
    plot_plan(near, out_dir / "view.png", window=window)
    plot_d_n(xyz, faces, vertices["d_n"], out_dir / "d_n.png")
    plot_density(xyz, faces, vertices["d_n"], out_dir / "density.png")
    plot_relief(near, out_dir / "relief.png", window=window)
    files = {"relief": "relief.png", "view": "view.png", "d_n_map": "d_n.png", "density": "density.png"}
    if (out_dir / "simplification_curve.png").exists():
        files["simplification_curve"] = "simplification_curve.png"
    return files


#: the worker's steps reported before it forks its compute child (a thread started in this
#: process before the fork could hold a lock the child then waits for forever, e.g. numba's)
_BEFORE_THE_FORK = ("select", "fetch")


class _WarmUp:
    """The pictures' warm-up (:func:`_warm_up_pictures`) in a thread of its own, started once."""

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=_warm_up_pictures, name="pictures-warm-up", daemon=True)
            self._thread.start()

    def join(self) -> None:
        self.start()
        assert self._thread is not None
        self._thread.join()


def _warm_up_pictures() -> None:
    """The pictures' first-use costs (:func:`collar.plots.warm_up`, the window selection's kernel),
    paid while the worker's child computes, the checks wait for their reads and the export for
    the terrain (1.1-3 s of the pictures at load 3.6-6; at 10 k the export alone is too short to
    hide them). A failure here only means the pictures pay it themselves."""
    try:
        from collar import integrate, plots

        integrate.compile_kernels()
        plots.warm_up()
    except Exception as exc:  # an optimisation: the pictures report real errors themselves
        log.debug("pictures warm-up failed: %s", exc)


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


def _part_counts(plan: Integration) -> dict[str, int]:
    """Faces of the integrated model per part, as exported here (the layers must show as many)."""
    from collar.gis.styles import PART_NAMES

    per_part = plan.faces_per_part()
    return {"faces": plan.n_faces, **{f"{name}_faces": per_part.get(code, 0) for code, name in PART_NAMES.items()}}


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
