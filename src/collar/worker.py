"""The worker: claims queued runs, runs step 1 (in the database) and steps 2–4, checks the
result, writes it back.

Claims use ``FOR UPDATE SKIP LOCKED`` so many workers on many machines share one database; apply
runs on one terrain are claimed one at a time (``model.claim_run``). Step 1 runs as SQL under the
claim, so queueing takes ~12 ms and workers select in parallel (100 runs queued in 1.3 s against
0.53 s per call with step 1 in the caller; bench ``queue``). A worker sleeps on
``LISTEN collar_runs`` between runs, sends a heartbeat from a side thread (which also notices
cancellation), and puts runs of workers that stopped heartbeating back in the queue. Results, the
``done`` status and, for an apply run, the next terrain version are written in one transaction.

Faults: a worker that loses its database (PostgreSQL restarted, network cut) reconnects with
backoff and keeps serving; the run it was working is given back to the queue on reconnecting.
The forked compute child dies with its worker (parent-death signal), and so do the processes it
started. Every worker looks for stale runs on a timer, busy or idle.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path

import numpy as np
import psycopg

from collar.db import runs as q
from collar.db.borders import AUTO_SET, ensure_auto_borders
from collar.db.connect import connect
from collar.db.meshes import export_mesh_by_id
from collar.errors import CollarError, TriangulationError
from collar.integrate import Integration, MeshArrays, MeshLike, plan_integration
from collar.mesh import ORIGIN_LR, TriMesh
from collar.quality import failed_invariants, run_checks, surface_checks, warnings_of
from collar.transition import TransitionParams, TransitionResult, build_transition_surface
from collar.triangulate import CollarInput

log = logging.getLogger(__name__)

HEARTBEAT_S = 5.0
#: a run is stale after this long without a heartbeat: 6 missed beats (procrastinate: 10 s beats,
#: stalled after 30 s). Stale checks run every STALE_CHECK_S, so a run of a killed worker is
#: back in work within about 30-35 s.
STALE_AFTER_S = 30.0
STALE_CHECK_S = 5.0
#: reconnect delays after a lost connection: doubling from 0.5 s up to 10 s
BACKOFF_S = (0.5, 10.0)

Progress = Callable[[str, float], None]


class RunCancelled(CollarError):
    """The run was cancelled while it was being worked on."""


class ConnectionLost(CollarError):
    """The worker lost its database connection in the middle of a run."""

    def __init__(self, run_id: int, cause: BaseException) -> None:
        super().__init__(f"lost the database connection while working run {run_id}: "
                         f"{str(cause).strip().splitlines()[0] if str(cause).strip() else type(cause).__name__}")
        self.run_id = run_id


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


@dataclass
class _Beat:
    """Shared between the run and its heartbeat thread."""

    step: str = "claimed"
    progress: float = 0.0
    cancelled: threading.Event = field(default_factory=threading.Event)
    stop: threading.Event = field(default_factory=threading.Event)
    #: stops the statement the run's own connection is executing (a cancel request, as Ctrl-C in
    #: psql): step 1 is one SQL statement of tens of seconds at 1 M collar vertices, so a cancel
    #: is acted on inside it, not after it returns
    interrupt: Callable[[], None] | None = None


# overall progress: each step owns a slice of 0..1
_SLICES = {"select": (0.0, 0.10), "fetch": (0.10, 0.15), "triangulate": (0.15, 0.35), "blend": (0.35, 0.50),
           "simplify": (0.50, 0.80), "check": (0.80, 0.90), "write": (0.90, 1.0)}


def _heartbeat(dsn: str, run_id: int, worker: str, beat: _Beat) -> None:
    """Beat every HEARTBEAT_S; also the busy worker's stale-run timer (every STALE_CHECK_S)."""
    conn: psycopg.Connection | None = None
    last_check = time.monotonic()
    while not beat.stop.wait(HEARTBEAT_S):
        try:
            if conn is None or conn.closed:
                conn = psycopg.connect(dsn, autocommit=True, connect_timeout=5)
            still_ours = q.heartbeat(conn, run_id, worker, progress=beat.progress, step=beat.step)
            if time.monotonic() - last_check >= STALE_CHECK_S:
                last_check = time.monotonic()
                q.requeue_stale(conn, STALE_AFTER_S)
        except psycopg.Error as exc:  # a lost connection must not end the heartbeats
            log.warning("heartbeat for run %s failed (%s); retrying", run_id, str(exc).strip())
            if conn is not None:
                conn.close()
            conn = None
            continue
        if not still_ours:
            beat.cancelled.set()  # cancelled, requeued to another worker, or deleted
            _interrupt(beat)
            break
    if conn is not None:
        conn.close()


def _interrupt(beat: _Beat) -> None:
    """Stop the run's statement, if one is running (an idle connection ignores the request). What
    it was doing rolls back: step 1 is one transaction, the reads before and after it read only,
    and the write-back starts after the heartbeats have stopped."""
    if beat.interrupt is None:
        return
    try:
        beat.interrupt()
    except psycopg.Error as exc:  # the cancel is a courtesy: the next progress report stops the run anyway
        log.warning("could not stop the statement of a cancelled run (%s)", str(exc).strip())


def _report_quietly(report: Callable[[str, float], None], step: str, frac: float) -> None:
    """Progress from inside a database call (step 1's notices): a cancel cannot be raised there
    (psycopg's notice dispatch); the heartbeat stops the statement instead (:func:`_interrupt`)."""
    with contextlib.suppress(RunCancelled):
        report(step, frac)


def process_run(dsn: str, run: q.Run, worker: str, *, progress: Progress | None = None,
                curve_png: Path | None = None, hr_mesh: TriMesh | None = None,
                on_written: Callable[[TransitionResult, q.RunZones], None] | None = None,
                on_writing: Callable[[q.Run], None] | None = None, layer_indexes: bool = True) -> bool:
    """Work one claimed run to ``done`` (True) or ``failed``/``cancelled`` (False).

    ``hr_mesh``: the run's HR model as loaded, when the caller holds it (``collar run``), so the
    checks do not read it back (2 M faces: ~9 s). ``on_written`` gets the result and the run's
    zones (:class:`collar.db.runs.RunZones`, as the checks read them) once it is written, so
    the caller can export it without reading either back; ``on_writing`` the run
    as the write begins (:func:`collar.db.runs.read_terrain_aside`); ``layer_indexes``: see
    :func:`collar.db.runs.write_results`.
    """
    beat = _Beat()

    def report(step: str, frac: float) -> None:
        lo, hi = _SLICES.get(step, (beat.progress, beat.progress))
        beat.step, beat.progress = step, lo + (hi - lo) * min(max(frac, 0.0), 1.0)
        if beat.cancelled.is_set():
            raise RunCancelled(f"run {run.run_id} was cancelled")
        if progress:
            progress(step, frac)

    thread = threading.Thread(target=_heartbeat, args=(dsn, run.run_id, worker, beat), daemon=True)
    thread.start()
    # autocommit: each `with conn.transaction()` below is then a real transaction, not a savepoint
    try:
        conn = connect(dsn, migrate=False, autocommit=True)
    except CollarError as exc:
        beat.stop.set()
        raise ConnectionLost(run.run_id, exc) from exc
    beat.interrupt = getattr(conn, "cancel_safe", conn.cancel)  # cancel_safe: psycopg >= 3.2
    try:
        report("select", 0.0)
        if run.border_set == AUTO_SET:  # border_set => 'auto': detected here unless done ahead
            ensure_auto_borders(conn, run.hr_model_id, run.lr_model_id, sigma_h=run.params.get("sigma_h"),
                                lr_version=run.lr_version)
        # step 1 in the database, under this worker's claim; its fractions relayed from its notices
        run = q.step_one(conn, run, progress=lambda f: _report_quietly(report, "select", f))
        data, result = _steps_two_to_four(conn, run, report, curve_png, hr_xyz=getattr(hr_mesh, "vertices", None))
        return _check_and_write(conn, run, worker, data, result, report, beat, thread, progress=progress,
                                hr_mesh=hr_mesh, on_written=on_written, on_writing=on_writing,
                                layer_indexes=layer_indexes)
    except RunCancelled:
        log.info("run %s cancelled", run.run_id)
        return False
    except psycopg.Error as exc:
        if beat.cancelled.is_set() and not (conn.broken or conn.closed):
            log.info("run %s cancelled (its statement was stopped)", run.run_id)
            return False
        if conn.broken or conn.closed:  # not the run's fault: the worker reconnects and gives it back
            raise ConnectionLost(run.run_id, exc) from exc
        _fail(conn, run, worker, beat, exc)
        return False
    except Exception as exc:  # the run row must say why, whatever broke
        if beat.cancelled.is_set():  # e.g. step 1's statement stopped (translated to a CollarError)
            log.info("run %s cancelled (its statement was stopped: %s)", run.run_id, exc)
            return False
        _fail(conn, run, worker, beat, exc)
        return False
    finally:
        beat.stop.set()
        conn.close()


def _check_and_write(conn: psycopg.Connection, run: q.Run, worker: str, data: q.StepOneData, result: TransitionResult,
                     report: Progress, beat: _Beat, thread: threading.Thread, *, progress: Progress | None,
                     hr_mesh: TriMesh | None, on_written: Callable[[TransitionResult, q.RunZones], None] | None,
                     on_writing: Callable[[q.Run], None] | None, layer_indexes: bool) -> bool:
    """The invariants checked, then the result written in one transaction (a failed invariant is
    written as the run's failure); True when the run is ``done``."""
    report("check", 0.0)
    t = time.perf_counter()
    checks, zones = check_result(conn, run, result, data, hr_mesh=hr_mesh, progress=lambda f: report("check", f))
    result.timings["check_s"] = time.perf_counter() - t
    report("write", 0.0)
    # write_results holds the run row until it commits: a heartbeat could only queue behind it
    beat.stop.set()
    thread.join()
    rep = make_report(run, result, checks)
    invalid = invariant_error(checks)
    if on_writing is not None and invalid is None:
        on_writing(run)
    written = q.write_results(conn, run, worker, vertices=result.vertices, faces=result.faces,
                              counts=result.counts, timings=result.timings, report=rep,
                              warnings=len(rep["warnings"]), invalid=invalid,
                              progress=lambda f: progress("write", f) if progress else None, layer_indexes=layer_indexes)
    if not written:
        log.info("run %s was cancelled or taken over; results discarded", run.run_id)
        return False
    if invalid is not None:
        log.error("run %s failed: %s", run.run_id, invalid)
        return False
    log.info("run %s done: %d transition faces", run.run_id, len(result.faces))
    if on_written is not None:
        on_written(result, zones)
    return True


def _steps_two_to_four(conn: psycopg.Connection, run: q.Run, report: Progress, curve_png: Path | None, *,
                       hr_xyz: np.ndarray | None = None) -> tuple[q.StepOneData, TransitionResult]:
    """Fetch what step 1 left, run steps 2–4 in the isolated child; ``fetch_s`` among the timings.
    ``hr_xyz``: the HR model's vertices when the caller holds them (see :func:`collar.db.runs.fetch_step_one`)."""
    t0 = time.perf_counter()
    report("fetch", 0.0)
    kw = {} if hr_xyz is None else {"hr_xyz": hr_xyz}  # (test stand-ins of fetch_step_one take no hr_xyz)
    data = q.fetch_step_one(conn, run, progress=lambda f: report("fetch", f), **kw)
    inp = CollarInput(hr_xyz=data.hr_xyz, hr_id=data.hr_vertex_id, hr_z_low=data.hr_z_low,
                      lr_xyz=data.lr_xyz, lr_id=data.lr_vertex_id, lr_z_high=data.lr_z_high,
                      lr_faces=data.lr_faces, inner_loops=data.inner_loops, outer_loop=data.outer_loop)
    fetch_s = time.perf_counter() - t0
    params = TransitionParams.from_dict(run.params)
    ring = None
    if params.eps_strategy == "lr-irregularity":  # zone C inside one LR triangle: its LR ring
        local, _, _ = q.fetch_lr_mesh(conn, run, local=True)
        ring = (local.vertices, local.faces)
    result = run_isolated(build_transition_surface, inp, params, progress=report, curve_png=curve_png, lr_ring=ring)
    result.timings["fetch_s"] = fetch_s
    return data, result


def _fail(conn: psycopg.Connection, run: q.Run, worker: str, beat: _Beat, exc: BaseException) -> None:
    """Mark the run failed with one line saying why (the traceback only for bugs, in the log)."""
    message = exc.one_line() if isinstance(exc, CollarError) else f"{type(exc).__name__}: {exc}"
    if isinstance(exc, CollarError):
        log.error("run %s failed: %s", run.run_id, message)
    else:  # a bug, not bad input: keep the traceback in the log
        log.exception("run %s failed: %s", run.run_id, message)
    try:
        q.fail(conn, run.run_id, worker, error=message, step=f"failed in {beat.step}",
               code=getattr(exc, "sqlstate", None))
    except psycopg.Error as db_exc:
        if conn.broken or conn.closed:
            raise ConnectionLost(run.run_id, db_exc) from exc
        raise


def run_isolated(fn: Callable, *args: object, progress: Progress, **kwargs: object):
    """Run steps 2–4 in a forked child so a crash inside Triangle (it can segfault on degenerate
    input instead of raising) fails the run instead of killing the worker. Progress comes back
    through a pipe."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    parent = os.getpid()

    def child() -> None:
        _die_with_parent(parent)
        try:
            res = fn(*args, progress=lambda step, frac: send.send(("progress", step, frac)), **kwargs)
            _send_result(send, res)
        except BaseException as exc:
            send.send(("error", exc))
        finally:
            send.close()

    proc = ctx.Process(target=child)  # not a daemon: the curve strategy starts its own pool
    proc.start()
    send.close()
    last = ("triangulate", 0.0)
    try:
        while True:
            if not recv.poll(1.0):
                progress(*last)  # re-reports the last step: raises RunCancelled once cancelled
                continue
            try:
                msg = recv.recv()
            except EOFError:
                proc.join()
                raise TriangulationError(
                    f"the computation process died (exit code {proc.exitcode}; a negative code is a signal, "
                    "-11 a segmentation fault inside Triangle)",
                    hint="the collar likely holds duplicate points or a vertex lying on a border edge; "
                         "check the HR mesh near the borders",
                ) from None
            if msg[0] == "progress":
                last = (msg[1], msg[2])
                progress(*last)
            elif msg[0] == "result":
                return _receive_result(recv, msg[1], msg[2])
            else:
                raise msg[1]
    finally:
        if proc.is_alive():
            _kill_group(proc)
        proc.join()
        recv.close()


def _send_result(send: Connection, res: object) -> None:
    """Send the result with its arrays out of band (pickle protocol 5): each array's bytes go
    through the pipe as they are, so neither side holds a pickled copy of all of them beside
    the arrays (at 1 M collar vertices the result is ~0.3 GB)."""
    buffers: list[pickle.PickleBuffer] = []
    head = pickle.dumps(res, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    send.send(("result", head, [r.nbytes for r in raws]))
    for r in raws:
        send.send_bytes(r)


def _receive_result(recv: Connection, head: bytes, sizes: list[int]) -> object:
    """The other end of :func:`_send_result`: each array is received into its own writable buffer."""
    buffers = []
    for n in sizes:
        buf = bytearray(n)
        if n:
            recv.recv_bytes_into(buf)
        else:
            recv.recv_bytes()
        buffers.append(buf)
    return pickle.loads(head, buffers=buffers)


def _die_with_parent(parent: int) -> None:
    """In the compute child: lead a process group of its own, and have the kernel signal it when
    the worker dies (SIGKILL included); the signal handler then takes the whole group down, so
    the processes the child started (the curve strategy's pool) go too. Without this a killed
    worker left its child running for ever (~0.5 GB, stuck writing to a dead pipe)."""
    import signal

    os.setpgid(0, 0)
    signal.signal(signal.SIGTERM, lambda *_: os.killpg(0, signal.SIGKILL))
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux: the pipe EOF (BrokenPipeError on send) ends the child
        pass
    if os.getppid() != parent:  # the worker died before the signal was armed
        os.killpg(0, signal.SIGKILL)


def _kill_group(proc: BaseProcess) -> None:
    """Kill the compute child and everything it started (it leads its own process group)."""
    import signal

    if proc.pid is not None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:  # the child had not made its group yet
            pass
    proc.kill()


def check_result(conn: psycopg.Connection, run: q.Run, result: TransitionResult, data: q.StepOneData, *,
                 hr_mesh: TriMesh | None = None, progress: Callable[[float], None] | None = None,
                 ) -> tuple[list[dict], q.RunZones]:
    """The checks of docs/design.md §5 on the integrated model around the collar (``progress``:
    fraction done), and the run's zones they read (the export of ``collar run`` reuses them).

    The model around the collar is read and assembled in a side thread (on ``conn``, which this
    thread leaves alone meanwhile) while the checks that need the transition alone run here:
    the reads (face ids of the zones, the LR faces near the collar; ~1.5 s of the database's
    time at 1 M collar vertices, 3.4 s at load 7) then cost no wall time of their own. The
    checks are the same ones, on the same arrays, in the same order."""
    from concurrent.futures import ThreadPoolExecutor

    say = progress or (lambda f: None)
    mesh = result.mesh
    kept = result.kept if result.kept is not None else np.ones(mesh.n_vertices, bool)
    eps_max = result.epsilon.get("value")
    eps = float(eps_max) if isinstance(eps_max, (int, float)) else None
    txyz = np.column_stack([result.vertices["x"], result.vertices["y"], result.vertices["z"]])
    stats = dict(result.simplify_stats) or None
    origin, on_border = result.vertices["origin"], (mesh.on_outer_border | mesh.on_inner_border)[kept]
    with ThreadPoolExecutor(1, thread_name_prefix="check-read") as pool:
        around = pool.submit(_read_around, conn, run, result, hr_mesh)
        try:
            surface = surface_checks(txyz, result.faces, n_inner_borders=len(data.inner_loops), simplify_stats=stats,
                                     eps_max=eps, origin=origin, on_border=on_border)
            say(0.3)
        except BaseException:
            around.cancel()
            raise
        zones, (integrated, lr, lr_keep, hr, hr_object) = around.result()
    say(0.4)
    # the outer border as step 2 realised it: the user's border with the crossings and the LR
    # vertices on it (a face under a crossing rounded 1e-10 off the border line is on its side)
    outer_xy = mesh.xyz[mesh.outer_chain, :2]
    checks = run_checks(
        integrated, lr=lr, lr_keep_face=lr_keep, hr=hr, hr_object_face=hr_object,
        transition_xyz=txyz, transition_faces=result.faces, n_inner_borders=len(data.inner_loops),
        outer_border_xy=outer_xy, d_n=result.vertices["d_n"], unsimplified=result.unsimplified,
        simplify_stats=stats, eps_max=eps, origin=origin, on_border=on_border, surface=surface,
        progress=lambda f: say(0.4 + 0.6 * f),
    )
    return checks, zones


def _read_around(conn: psycopg.Connection, run: q.Run, result: TransitionResult, hr_mesh: TriMesh | None,
                 ) -> tuple[q.RunZones, tuple[TriMesh, TriMesh, np.ndarray, TriMesh, np.ndarray]]:
    """The run's zones, and the integrated model around the collar made with them (the checks' reads)."""
    zones = q.fetch_zones(conn, run.run_id)
    return zones, assemble_integrated(conn, run, result.vertices, result.faces, lr_scope="local", hr_mesh=hr_mesh,
                                      zones=zones)


def invariant_error(checks: list[dict]) -> str | None:
    """``model.runs.error`` for the first failed invariant (check, value, limit, location), or None."""
    bad = failed_invariants(checks)
    if not bad:
        return None
    c = bad[0]
    at = c.get("at") or c.get("first_crack_at")
    where = f" at {at[0]:.6f}, {at[1]:.6f}" if at else ""
    more = f" (and {', '.join(b['name'] for b in bad[1:])})" if len(bad) > 1 else ""
    return f"invariant {c['name']} failed: value {c['value']} > limit {c['limit']}{where}{more}"


def assemble_integrated(conn: psycopg.Connection, run: q.Run, vertices: dict[str, np.ndarray], faces: np.ndarray, *,
                        lr_scope: str = "local", hr_mesh: TriMesh | None = None, lr_mesh: TriMesh | None = None,
                        zones: q.RunZones | None = None) -> tuple[TriMesh, TriMesh, np.ndarray, TriMesh, np.ndarray]:
    """Integrated model + the inputs it was made of: (integrated, lr, lr_keep_face, hr, hr_object_face).

    ``vertices`` needs x, y, z, origin, source_vertex_id (N,) arrays; ``faces`` (F, 3) indexes them.
    ``lr_scope='local'`` reads only the LR faces near the collar (enough to check the seam);
    ``'all'`` reads the whole LR model. ``hr_mesh`` / ``lr_mesh``: the models as loaded, when the
    caller still holds them (vertex and face ids are their indices), so they are not read back.
    """
    plan, lr, lr_keep, hr, hr_object = plan_integrated(conn, run, vertices, faces, lr_scope=lr_scope, hr_mesh=hr_mesh,
                                                      lr_mesh=lr_mesh, zones=zones)
    return plan.mesh(), TriMesh(lr.vertices, lr.faces), lr_keep, TriMesh(hr.vertices, hr.faces), hr_object


def plan_integrated(conn: psycopg.Connection, run: q.Run, vertices: dict[str, np.ndarray], faces: np.ndarray, *,
                    lr_scope: str = "local", hr_mesh: TriMesh | None = None, lr_mesh: TriMesh | None = None,
                    lr_arrays: tuple[MeshArrays, np.ndarray, np.ndarray] | None = None,
                    zones: q.RunZones | None = None,
                    ) -> tuple[Integration, MeshLike, np.ndarray, MeshLike, np.ndarray]:
    """:func:`assemble_integrated` without assembling: the :class:`Integration` plan (which streams
    the model to a PLY) and its inputs. ``lr_scope='all'`` fetches the terrain with int32 faces
    (:func:`collar.db.runs.fetch_lr_arrays`) when the caller does not hold it, as the mesh or
    as ``lr_arrays`` (what that function returned for the run, read ahead); ``zones`` are
    read when the caller does not hold them (the checks' :func:`check_result` returns them)."""
    full_hr = hr_mesh if hr_mesh is not None else export_mesh_by_id(conn, "hr", run.hr_model_id)
    zones = zones if zones is not None else q.fetch_zones(conn, run.run_id)
    # HR faces in neither zone (outside a user-given outer border, or not connected to the
    # object or the collar) are not part of the result; masks do what union1d/isin did by
    # hashing (10 s for 2 M faces)
    is_object = _id_mask(zones.hr_a, full_hr.n_faces)
    used = np.flatnonzero(is_object | _id_mask(zones.hr_c, full_hr.n_faces))
    hr = MeshArrays(full_hr.vertices, full_hr.faces[used])
    hr_object = is_object[used]
    lr: MeshLike
    if lr_mesh is not None and lr_scope == "all":
        lr, lr_vertex_ids, lr_face_ids = lr_mesh, np.arange(lr_mesh.n_vertices), np.arange(lr_mesh.n_faces)
    elif lr_arrays is not None and lr_scope == "all":
        lr, lr_vertex_ids, lr_face_ids = lr_arrays
    else:
        lr, lr_vertex_ids, lr_face_ids = q.fetch_lr_arrays(conn, run, local=lr_scope == "local")
    imported = zones.lr_imported
    lr_keep = np.ones(len(lr_face_ids), dtype=bool)
    imported = imported.astype(lr_face_ids.dtype)  # (searchsorted would copy 10 M int32 ids to int64)
    at = np.searchsorted(lr_face_ids, imported)
    hit = at < len(lr_face_ids)
    hit[hit] = lr_face_ids[at[hit]] == imported[hit]
    lr_keep[at[hit]] = False
    origin = np.asarray(vertices["origin"], dtype=np.uint8)
    source = np.asarray(vertices["source_vertex_id"], dtype=np.int64).copy()
    is_lr = origin == ORIGIN_LR
    source[is_lr] = np.searchsorted(lr_vertex_ids, source[is_lr].astype(lr_vertex_ids.dtype))
    xyz = np.column_stack([vertices["x"], vertices["y"], vertices["z"]])
    plan = plan_integration(lr, lr_keep, hr, hr_object, xyz, faces, origin, source)
    return plan, lr, lr_keep, hr, hr_object


def _id_mask(ids: np.ndarray, n: int) -> np.ndarray:
    """(n,) bool, True at ``ids`` (face ids are indices of the model as loaded)."""
    mask = np.zeros(n, dtype=bool)
    mask[ids] = True
    return mask


def make_report(run: q.Run, result: TransitionResult, checks: list[dict]) -> dict:
    counts = {**run.counts, **result.counts}
    timings = {**run.timings, **result.timings}
    d_n = result.vertices["d_n"]
    return {
        "run_id": run.run_id,
        "params": run.params,
        "counts": counts,
        "timings": timings,
        "epsilon": result.epsilon,
        "simplification": _simplification_summary(result),
        "checks": checks,
        "invariants_passed": not failed_invariants(checks),
        "warnings": warnings_of(checks),
        "min_angle": _min_angle(checks),
        "all_checks_passed": all(c.get("passed") is not False for c in checks),
        "d_n": {"min": float(d_n.min()), "max": float(d_n.max())} if len(d_n) else {},
    }


def _min_angle(checks: list[dict]) -> dict:
    """The smallest transition angle, where and why (from ``no_slivers``)."""
    c = next((c for c in checks if c["name"] == "no_slivers"), {})
    return {"degrees": c.get("value"), "at": c.get("at"), "cause": c.get("cause")}


def _simplification_summary(result: TransitionResult) -> dict:
    """Triangle counts before/after, and the deviation the simplifier measured (exactly, on the
    overlay with the unsimplified surface) against the bound."""
    st = result.simplify_stats
    out: dict = {
        "faces_before": result.counts["transition_faces_unsimplified"],
        "faces_after": result.counts["transition_faces"],
        "vertices_removed": int(st.get("removed", 0)),
    }
    eps_max = result.epsilon.get("value")
    if st:
        out["max_vertical_deviation"] = st.get("max_abs_dz")
        out["max_deviation_minus_eps"] = st.get("max_excess")  # <= 0 (within float slack): bound held
        out["float_slack"] = st.get("slack")
        if eps_max:
            out["max_deviation_over_eps_max"] = float(st.get("max_abs_dz", 0.0)) / float(eps_max)
        out["seconds"] = st.get("seconds")
    return out


def run_worker(dsn: str, *, once: bool = False, poll_s: float = 30.0, run_id: int | None = None,
               progress: Progress | None = None, curve_png: Path | None = None) -> int:
    """Work runs until stopped (or, with ``once``, until the queue is empty). Returns runs worked.

    A lost connection (PostgreSQL restarted, network cut) is logged on one line and retried with
    backoff, for ever: the worker keeps serving once the database is back, and first gives back
    the run it was working when the connection went.
    """
    name = worker_name()
    state = _WorkerState()
    delay = BACKOFF_S[0]
    while True:
        try:
            return _serve(dsn, name, state, once=once, poll_s=poll_s, run_id=run_id, progress=progress,
                          curve_png=curve_png)
        except (psycopg.OperationalError, psycopg.InterfaceError, ConnectionLost) as exc:
            if isinstance(exc, ConnectionLost):
                state.to_release = exc.run_id
            if state.just_connected:  # it had worked again: start the backoff afresh
                delay, state.just_connected = BACKOFF_S[0], False
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            log.warning("worker %s: database connection lost (%s); reconnecting in %.1f s", name, first, delay)
            time.sleep(delay)
            delay = min(delay * 2, BACKOFF_S[1])


@dataclass
class _WorkerState:
    worked: int = 0
    to_release: int | None = None  # a run given up on a lost connection, to hand back
    connected_once: bool = False
    just_connected: bool = False


def _serve(dsn: str, name: str, state: _WorkerState, *, once: bool, poll_s: float, run_id: int | None,
           progress: Progress | None, curve_png: Path | None) -> int:
    """One connection's worth of serving: claim, work, wait; raises on a lost connection."""
    listener = psycopg.connect(dsn, autocommit=True, connect_timeout=5)
    try:
        q.listen(listener)
        if state.connected_once:
            log.info("worker %s: reconnected", name)
        state.connected_once = state.just_connected = True
        if state.to_release is not None:
            if q.release(listener, state.to_release, name):
                log.info("run %s given back to the queue", state.to_release)
            state.to_release = None
        while True:
            q.requeue_stale(listener, STALE_AFTER_S)
            run = q.claim(listener, name, run_id)
            if run is None:
                if once:
                    return state.worked
                # wake on NOTIFY, or on the stale-check timer
                for _ in listener.notifies(timeout=min(poll_s, STALE_CHECK_S), stop_after=1):
                    pass
                continue
            log.info("claimed run %s", run.run_id)
            process_run(dsn, run, name, progress=progress, curve_png=curve_png)
            state.worked += 1
            if run_id is not None:
                return state.worked
    finally:
        listener.close()
