"""The ``collar`` command line: thin; parses, calls, prints.

Every command that needs a database takes ``--dsn`` (or ``$COLLAR_DSN`` / the ``PG*``
variables) and otherwise uses the embedded cluster, starting it if needed. Errors print one
line on stderr and exit non-zero (2 bad input, 3 database, 4 failed run, 1 other).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from collar.eps_strategies import STRATEGIES
from collar.errors import CollarError, InputError

if TYPE_CHECKING:
    from collar.mesh import TriMesh

log = logging.getLogger("collar")


def _setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose else logging.INFO)
    if sys.stderr.isatty():
        from rich.logging import RichHandler

        handler: logging.Handler = RichHandler(show_path=False, show_time=False)
        fmt = "%(message)s"
    else:
        handler = logging.StreamHandler(sys.stderr)
        fmt = "%(asctime)s %(levelname)s %(name)s: %(message)s"
    handler.setFormatter(logging.Formatter(fmt))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)


dsn_option = click.option(
    "--dsn", envvar="COLLAR_DSN", default=None,
    help="PostgreSQL connection URL (default: $COLLAR_DSN, the PG* variables, else the embedded cluster).",
)
data_dir_option = click.option(
    "--data-dir", envvar="COLLAR_DATA_DIR", type=click.Path(path_type=Path), default=None,
    help="Folder of the embedded cluster (default: ~/.local/share/collar/cluster; /var/lib/collar/cluster as root).",
)


def _connect(dsn: str | None, data_dir: Path | None = None):
    from collar.db.connect import connect, resolve_dsn

    return connect(resolve_dsn(dsn, data_dir=data_dir))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More log output.")
@click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors.")
@click.version_option(package_name="collar")
def cli(verbose: int, quiet: bool) -> None:
    """Embed a high-resolution mesh into a terrain TIN with a seamless transition surface."""
    _setup_logging(verbose, quiet)


# -- db ------------------------------------------------------------------------------------
@cli.group()
def db() -> None:
    """Manage the embedded local PostGIS cluster and the schema."""


def _cluster(data_dir: Path | None, port: int | None, listen: str | None):
    from collar.db.cluster import Cluster, default_data_dir

    return Cluster(data_dir or default_data_dir(), port=port, listen=listen)


_port_option = click.option("--port", type=click.IntRange(1, 65535), default=None,
                            help="Port number (also names the socket); default: as remembered from the last "
                                 "`db up`, else 5439.")


@db.command("up")
@data_dir_option
@_port_option
@click.option("--listen", default=None,
              help="Also listen on these TCP addresses (e.g. localhost), with a generated password; "
                   "'' = socket only. Remembered for later commands.")
def db_up(data_dir: Path | None, port: int | None, listen: str | None) -> None:
    """Initialise (once) and start the embedded cluster, then apply migrations."""
    from collar.db.connect import connect

    cluster = _cluster(data_dir, port, listen)
    cluster.up()
    connect(cluster.url()).close()
    click.echo(cluster.url())
    if cluster.listen:
        click.echo(f"listening on {cluster.listen}:{cluster.port}; password of role postgres in "
                   f"{cluster.password_file} (mode 0600); `collar db url` prints the URL with it", err=True)


@db.command("down")
@data_dir_option
@_port_option
def db_down(data_dir: Path | None, port: int | None) -> None:
    """Stop the embedded cluster (its data stays)."""
    _cluster(data_dir, port, None).down()


@db.command("status")
@data_dir_option
@_port_option
def db_status(data_dir: Path | None, port: int | None) -> None:
    """Print the embedded cluster's state as JSON; exit 1 if it is not running."""
    status = _cluster(data_dir, port, None).status()
    click.echo(json.dumps(status, indent=2))
    sys.exit(0 if status["running"] else 1)


@db.command("url")
@data_dir_option
@_port_option
@click.option("--socket", "socket_only", is_flag=True, help="The unix-socket URL even when the cluster listens on TCP.")
def db_url(data_dir: Path | None, port: int | None, socket_only: bool) -> None:
    """Print the connection URL of the embedded cluster (TCP with its password when it listens on TCP)."""
    cluster = _cluster(data_dir, port, None)
    click.echo((None if socket_only else cluster.tcp_url()) or cluster.url())


@db.command("migrate")
@dsn_option
@data_dir_option
@click.option("--reapply-sql", is_flag=True,
              help="Apply the SQL functions of sql/ even when unchanged (idempotent; restores dropped triggers).")
def db_migrate(dsn: str | None, data_dir: Path | None, reapply_sql: bool) -> None:
    """Apply pending migrations and SQL functions (a no-op when up to date)."""
    from collar.db.connect import connect, resolve_dsn
    from collar.db.migrate import migrate

    conn = connect(resolve_dsn(dsn, data_dir=data_dir), migrate=False)
    applied = migrate(conn, reapply_sql=reapply_sql)
    conn.commit()
    click.echo(f"applied {len(applied)} migration(s)" + (f": {', '.join(map(str, applied))}" if applied else ""))


# -- models --------------------------------------------------------------------------------
@cli.command("load")
@click.argument("kind", type=click.Choice(["hr", "lr"]))
@click.argument("file", type=click.Path(path_type=Path))
@click.option("--name", required=True, help="Model name (unique per kind).")
@click.option("--srid", type=int, default=0, show_default=True, help="EPSG code of the coordinates; 0 = local.")
@click.option("--replace", is_flag=True, help="Overwrite a model of the same name (refused if it has runs).")
@click.option("--cascade", is_flag=True, help="With --replace: also delete the old model's runs and their results.")
@click.option("--drop-degenerate", is_flag=True, help="Drop degenerate faces instead of failing.")
@click.option("--merge-duplicates", is_flag=True,
              help="Point faces at one vertex per repeated x, y, z (a build refuses duplicates in its collar).")
@dsn_option
@data_dir_option
def load(kind: str, file: Path, name: str, srid: int, replace: bool, cascade: bool, drop_degenerate: bool,
         merge_duplicates: bool, dsn: str | None, data_dir: Path | None) -> None:
    """Load a PLY mesh as an HR or LR model."""
    from collar.db.meshes import load_mesh
    from collar.oneshot import progress_display
    from collar.ply import read_ply

    if cascade and not replace:
        raise click.UsageError("--cascade only goes with --replace")
    mesh = read_ply(file, drop_degenerate=drop_degenerate)
    if merge_duplicates:
        mesh = _merged(mesh)
    conn = _connect(dsn, data_dir)
    step = f"load {kind.upper()}"
    with progress_display() as show:  # a bar on a terminal, fraction lines in a log
        info = load_mesh(conn, kind, mesh, name, srid=srid, source_file=str(file), replace=replace, cascade=cascade,
                         progress=lambda f: show(step, f))
    if kind == "lr":  # the first collar run --lr-model on it then reads no terrain from the database
        from collar.db.terrain import cache_loaded_terrain

        cache_loaded_terrain(conn, info.model_id, mesh)
    click.echo(f"loaded {kind} model {info.name!r} (id {info.model_id}): {info.n_points} vertices, {info.n_faces} faces")


def _merged(mesh: TriMesh) -> TriMesh:
    """``--merge-duplicates``: the merged mesh, saying how many vertices were merged."""
    from collar.mesh import merge_duplicate_vertices

    mesh, n = merge_duplicate_vertices(mesh)
    if n:
        click.echo(f"merged {n} duplicate vertices (kept as unreferenced vertices: ids do not change)")
    return mesh


@cli.command("export")
@click.argument("kind", type=click.Choice(["hr", "lr"]))
@click.argument("name")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="PLY file to write.")
@dsn_option
@data_dir_option
def export(kind: str, name: str, output: Path, dsn: str | None, data_dir: Path | None) -> None:
    """Write a loaded model back to a PLY file."""
    from collar.db.meshes import export_mesh
    from collar.ply import write_ply

    if output.is_dir():
        raise InputError(f"-o {output} is a folder", hint=f"give a file name, e.g. -o {output / (name + '.ply')}")
    mesh = export_mesh(_connect(dsn, data_dir), kind, name)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_ply(output, mesh)
    click.echo(f"wrote {output}: {mesh.n_vertices} vertices, {mesh.n_faces} faces")


@cli.command("models")
@click.argument("kind", type=click.Choice(["hr", "lr"]), required=False)
@dsn_option
@data_dir_option
def models(kind: str | None, dsn: str | None, data_dir: Path | None) -> None:
    """List loaded models."""
    from collar.db.meshes import list_models

    conn = _connect(dsn, data_dir)
    for k in [kind] if kind else ["hr", "lr"]:
        for m in list_models(conn, k):
            click.echo(f"{k}\t{m.name}\tid={m.model_id}\tsrid={m.srid}\tvertices={m.n_points}\tfaces={m.n_faces}")


# -- borders, runs, worker -----------------------------------------------------------------
@cli.group()
def borders() -> None:
    """Borders of an HR model (inner = object outline, outer = collar limit)."""


_snap_option = click.option("--snap", "snap", type=float, default=None,
                            help="Largest plan distance from a drawn border vertex to its HR vertex (default 0.05, data units).")


def _tolerance(snap: float | None):
    from dataclasses import replace

    from collar.tolerance import DEFAULT

    if snap is not None and not snap > 0:
        raise click.BadParameter("must be a positive distance", param_hint="--snap")
    return DEFAULT if snap is None else replace(DEFAULT, snap=snap)


@borders.command("load")
@click.argument("hr_name")
@click.argument("file", type=click.Path(path_type=Path), required=False)
@click.option("--from-table", default=None, help="Read borders drawn in QGIS from this PostGIS table (columns role, geom).")
@click.option("--set", "border_set", default="default", show_default=True, help="Name of the border set.")
@click.option("--replace", is_flag=True, help="Overwrite a border set of the same name.")
@_snap_option
@dsn_option
@data_dir_option
def borders_load(hr_name: str, file: Path | None, from_table: str | None, border_set: str, replace: bool,
                 snap: float | None, dsn: str | None, data_dir: Path | None) -> None:
    """Snap borders (GeoJSON FILE or --from-table; role inner/outer, outer may be "auto") to the HR mesh and store them."""
    from collar.db.borders import drawn_layer_geojson, load_borders_file, model_srid

    if (file is None) == (from_table is None):
        raise click.UsageError("give either a GeoJSON FILE or --from-table")
    conn = _connect(dsn, data_dir)
    source = drawn_layer_geojson(conn, from_table, model_srid(conn, hr_name)) if from_table else file
    assert source is not None  # one of the two is given (checked above)
    loops = load_borders_file(conn, hr_name, source, border_set=border_set, replace=replace, tol=_tolerance(snap))
    click.echo(f"stored border set {border_set!r} of {hr_name!r}: outer loop of {len(loops.outer)} vertices, "
               f"{len(loops.inner)} inner loop(s) of {', '.join(str(len(lp)) for lp in loops.inner)} vertices")


_detect_options = [
    click.option("--close-gap", type=click.IntRange(min=0), default=2, show_default=True,
                 help="Close gaps of the object region narrower than about twice this many HR edges."),
    click.option("--grow", type=click.IntRange(min=0), default=1, show_default=True,
                 help="Rings of HR faces added around the detected object (its foot is kept, never blended)."),
    click.option("--min-area", type=float, default=None, help="Drop object pieces smaller than this (default 16 h²)."),
    click.option("--outer-margin", type=float, default=None,
                 help="Outer border this far inside the HR boundary (default 2 h; 0 = the HR boundary)."),
    click.option("--min-ring", type=float, default=None, help="Narrowest collar ring allowed (default 4 h)."),
    click.option("--inner-from-table", default=None,
                 help="Inner borders from footprint polygons in this PostGIS table (SCHEMA.TABLE), mapped onto HR edges."),
    click.option("--id", "ids", multiple=True, help="Primary-key value of a footprint row (repeatable; default all rows)."),
]


def detect_options(fn):
    for opt in reversed(_detect_options):
        fn = opt(fn)
    return fn


def _detect_params(det_sigma_h: float | None, close_gap: int, grow: int, min_area: float | None,
                   outer_margin: float | None, min_ring: float | None):
    from collar.detect import DetectParams

    for name, v in (("--sigma-h", det_sigma_h), ("--min-area", min_area), ("--min-ring", min_ring)):
        if v is not None and not v > 0:
            raise click.BadParameter("must be positive", param_hint=name)
    if outer_margin is not None and outer_margin < 0:
        raise click.BadParameter("must be 0 or positive", param_hint="--outer-margin")
    return DetectParams(sigma_h=det_sigma_h, close_edges=close_gap, grow_edges=grow, min_object_area=min_area,
                        outer_margin=outer_margin, min_ring=min_ring)


@borders.command("detect")
@click.argument("hr_name")
@click.option("--lr", "lr_name", required=True, help="LR model (the terrain) to tell the object from.")
@click.option("--set", "border_set", default="auto", show_default=True, help="Border set to store.")
@click.option("--replace", is_flag=True, help="Overwrite a border set other than auto (auto is always replaced).")
@click.option("--sigma-h", "det_sigma_h", type=float, default=None,
              help="Height accuracy of the terrain: the Δz threshold is 5 σ_H (default: robust spread of Δz).")
@detect_options
@dsn_option
@data_dir_option
def borders_detect(hr_name: str, lr_name: str, border_set: str, replace: bool, det_sigma_h: float | None,
                   close_gap: int, grow: int, min_area: float | None, outer_margin: float | None,
                   min_ring: float | None, inner_from_table: str | None, ids: tuple[str, ...],
                   dsn: str | None, data_dir: Path | None) -> None:
    """Find the object(s) of HR_NAME over the terrain --lr (or map --inner-from-table footprints) and store the borders."""
    from collar.db.borders import detect_and_store

    if ids and not inner_from_table:
        raise click.UsageError("--id selects rows of --inner-from-table")
    params = _detect_params(det_sigma_h, close_gap, grow, min_area, outer_margin, min_ring)
    conn = _connect(dsn, data_dir)
    det = detect_and_store(conn, hr_name, lr_name, border_set=border_set, params=params,
                           inner_from_table=inner_from_table, ids=list(ids) or None, replace=replace)
    t = det.thresholds
    click.echo(f"stored border set {border_set!r} of {hr_name!r}: {len(det.inner)} inner border(s) "
               f"({', '.join(format(o['plan_area'], '.2f') for o in det.objects)} in plan), outer loop of {len(det.outer)} "
               f"vertices; Δz threshold {t['dz_threshold']:.3f} (spread {t['dz_spread']:.3f}), slope threshold "
               f"{t['slope_threshold_deg']:.1f}°, ring width {t['ring_width']:.3f}")


_weight_option = click.option("--weight", default="spline", show_default=True,
                              help="Blend weight: spline (eq. 3), linear, or power:A.")
_eps_options = [
    click.option("--eps-strategy", type=click.Choice(list(STRATEGIES)),
                 default=None, help="How to choose eps_max for simplification (default: value if --eps-max, "
                                    "sigma-h if --sigma-h, else none)."),
    click.option("--eps-max", type=float, default=None, help="Fixed eps_max in data units."),
    click.option("--sigma-h", type=float, default=None, help="LR height accuracy (eps_max = sigma_H)."),
    click.option("--simplify", type=click.Choice(["auto", "none"]), default="auto", show_default=True,
                 help="none: skip step 4 whatever the eps options say."),
    click.option("--density-floor", is_flag=True, help="Keep edges shorter than a bound growing from HR to LR spacing."),
]


def eps_options(fn):
    for opt in reversed(_eps_options):
        fn = opt(fn)
    return fn


def _eps_strategy(eps_strategy: str | None, eps_max: float | None, sigma_h: float | None, simplify: str) -> str:
    if simplify == "none":
        return "none"
    if eps_strategy:
        return eps_strategy
    return "value" if eps_max is not None else ("sigma-h" if sigma_h is not None else "none")


_apply_option = click.option("--apply", is_flag=True,
                             help="When the run succeeds, publish its result as the next version of the LR terrain.")


@cli.command("build")
@click.option("--hr", "hr_name", required=True, help="HR model name.")
@click.option("--lr", "lr_name", required=True, help="LR model name.")
@click.option("--set", "border_set", default="default", show_default=True, help="Border set.")
@_weight_option
@eps_options
@_apply_option
@dsn_option
@data_dir_option
def build(hr_name: str, lr_name: str, border_set: str, weight: str, eps_strategy: str | None, eps_max: float | None,
          sigma_h: float | None, simplify: str, density_floor: bool, apply: bool, dsn: str | None,
          data_dir: Path | None) -> None:
    """Queue a transition run (SQL model.build_transition) and print its id; a worker does the rest."""
    conn = _connect(dsn, data_dir)
    strategy = _eps_strategy(eps_strategy, eps_max, sigma_h, simplify)
    from collar.db.runs import build_transition

    click.echo(build_transition(conn, hr_name, lr_name, border_set=border_set, weight=weight, eps_strategy=strategy,
                                eps_max=eps_max, sigma_h=sigma_h, density_floor=density_floor, apply=apply))


@cli.command("apply")
@click.argument("run_id", type=int)
@dsn_option
@data_dir_option
def apply_cmd(run_id: int, dsn: str | None, data_dir: Path | None) -> None:
    """Publish a finished run as the next version of its LR terrain (a queued or running run: when it succeeds)."""
    from collar import api

    version = api.apply_run(_connect(dsn, data_dir), run_id)
    click.echo(f"run {run_id} applied as version {version}" if version is not None
               else f"run {run_id} will be applied when it succeeds")


@cli.command("versions")
@click.argument("lr_name")
@click.option("--check", is_flag=True,
              help="Check every version's TIN as stored (points at their faces' corners, no open seam edge); "
                   "exit 1 naming the bad versions and the repair.")
@dsn_option
@data_dir_option
def versions_cmd(lr_name: str, check: bool, dsn: str | None, data_dir: Path | None) -> None:
    """List the versions of an LR terrain (1 is the load; each apply or revert adds one)."""
    from collar import api

    if check:
        _check_versions(api.check_versions(_connect(dsn, data_dir), lr_name), lr_name)
        return
    click.echo(f"{'version':>7}  {'kind':<6}  {'run':>5}  {'hr model':<16}  {'faces':>10}  {'added':>8}  {'removed':>8}  created")
    for v in api.versions(_connect(dsn, data_dir), lr_name):
        what = v["hr_model"] or (f"-> {v['reverted_to']}" if v["reverted_to"] else "")
        click.echo(f"{v['version']:>6}{'*' if v['newest'] else ' '}  {v['kind']:<6}  {v['run_id'] or '':>5}  {what:<16}  "
                   f"{v['n_faces']:>10}  {v['faces_added']:>8}  {v['faces_removed']:>8}  {v['created_at']:%Y-%m-%d %H:%M:%S}")


def _check_versions(rows: list[dict], lr_name: str) -> None:
    """Print ``collar versions --check``'s table; bad versions: their hints, then exit 1."""
    click.echo(f"{'version':>7}  {'kind':<6}  {'run':>5}  {'faces':>10}  {'check':<5}  {'off corner':>10}  "
               f"{'worst dz m':>10}  {'open edges':>10}  at")
    for v in rows:
        dz = f"{v['worst_dz']:.4f}" if v["worst_dz"] is not None else ""
        click.echo(f"{v['version']:>7}  {v['kind']:<6}  {v['run_id'] or '':>5}  {v['n_faces']:>10}  "
                   f"{'ok' if v['ok'] else 'BAD':<5}  {v['corner_mismatch']:>10}  {dz:>10}  {v['open_edges']:>10}  {v['at'] or ''}")
    bad = [v for v in rows if not v["ok"]]
    for v in bad:
        click.echo(f"version {v['version']}: {v['hint']}")
    if bad:
        raise CollarError(f"{len(bad)} of the {len(rows)} versions of {lr_name} are not valid TINs: "
                          + ", ".join(str(v["version"]) for v in bad),
                          hint=f"revert to the last good version and apply again (see above); "
                               f"{'the newest version is fine' if rows[-1]['ok'] else 'the newest version is one of them'}")


@cli.command("revert")
@click.argument("lr_name")
@click.option("--to", "version", type=int, required=True, help="Version whose content becomes the newest again.")
@dsn_option
@data_dir_option
def revert_cmd(lr_name: str, version: int, dsn: str | None, data_dir: Path | None) -> None:
    """Make an earlier version of an LR terrain the newest again (as a new version; history is kept)."""
    from collar import api

    new = api.revert(_connect(dsn, data_dir), lr_name, version)
    click.echo(f"{lr_name}: version {new} has the content of version {version}")


@cli.command("worker")
@click.option("--once", is_flag=True, help="Work the queued runs, then exit.")
@click.option("--poll", type=float, default=30.0, show_default=True, help="Seconds between queue polls without NOTIFY.")
@dsn_option
@data_dir_option
def worker_cmd(once: bool, poll: float, dsn: str | None, data_dir: Path | None) -> None:
    """Claim queued runs (FOR UPDATE SKIP LOCKED) and compute them; woken by LISTEN/NOTIFY."""
    from collar.db.connect import resolve_dsn
    from collar.worker import run_worker

    url = resolve_dsn(dsn, data_dir=data_dir)
    _connect(url).close()  # migrations
    n = run_worker(url, once=once, poll_s=poll)
    click.echo(f"worked {n} run(s)")


@cli.command("status")
@click.argument("run_id", type=int)
@dsn_option
@data_dir_option
def status(run_id: int, dsn: str | None, data_dir: Path | None) -> None:
    """Print a run's status as JSON."""
    from collar.db.results import run_row

    row = run_row(_connect(dsn, data_dir), run_id)
    if row is None:
        raise InputError(f"run {run_id} does not exist",
                         hint="list runs with: SELECT run_id, status FROM model.runs ORDER BY run_id DESC")
    click.echo(json.dumps({k: v for k, v in row.items() if k != "report"}, default=str, indent=2))


@cli.command("cancel")
@click.argument("run_id", type=int)
@dsn_option
@data_dir_option
def cancel(run_id: int, dsn: str | None, data_dir: Path | None) -> None:
    """Cancel a queued or running run."""
    from collar.db.runs import cancel_run

    cancel_run(_connect(dsn, data_dir), run_id)
    click.echo(f"run {run_id} cancelled")


@cli.command("qgis")
@click.argument("run_id", type=int)
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Project file to write (.qgz or .qgs).")
@dsn_option
@data_dir_option
def qgis(run_id: int, output: Path, dsn: str | None, data_dir: Path | None) -> None:
    """Write a QGIS project of a finished run: its layers with their styles, the model's CRS, no prompts."""
    import psycopg

    from collar.db.connect import translate
    from collar.db.layers import run_project
    from collar.gis.project import write_qgz

    conn = _connect(dsn, data_dir)
    try:
        xml, layers = run_project(conn, run_id)
    except psycopg.Error as exc:
        raise translate(exc) from exc
    write_qgz(output, xml)
    click.echo(f"wrote {output}: {len(layers)} layers ({', '.join(f'{lyr.schema}.{lyr.name}' for lyr in layers)})")


@cli.command("run")
@click.option("--hr", "hr_file", type=click.Path(path_type=Path), required=True, help="HR mesh (PLY).")
@click.option("--lr", "lr_file", type=click.Path(path_type=Path), default=None, help="LR terrain TIN (PLY).")
@click.option("--lr-model", "lr_model", default=None, help="A loaded LR terrain instead of --lr (dtm, or dtm@N).")
@click.option("--borders", "borders_file", type=click.Path(path_type=Path), default=None,
              help="Borders (GeoJSON), or auto: detect them from the data (see collar borders detect).")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), required=True, help="Output folder.")
@click.option("--srid", type=int, default=0, show_default=True, help="EPSG code of both meshes (0 with --lr-model: the terrain's).")
@click.option("--hr-name", default=None, help="HR model name (default: file stem); replaced if it exists.")
@click.option("--lr-name", default=None, help="LR model name (default: file stem); replaced if it exists.")
@_weight_option
@eps_options
@_snap_option
@detect_options
@_apply_option
@dsn_option
@data_dir_option
def run_cmd(hr_file: Path, lr_file: Path | None, lr_model: str | None, borders_file: Path | None, out_dir: Path,
            srid: int, hr_name: str | None, lr_name: str | None, weight: str, eps_strategy: str | None,
            eps_max: float | None, sigma_h: float | None, simplify: str, density_floor: bool, snap: float | None,
            close_gap: int, grow: int, min_area: float | None, outer_margin: float | None, min_ring: float | None,
            inner_from_table: str | None, ids: tuple[str, ...], apply: bool, dsn: str | None,
            data_dir: Path | None) -> None:
    """One shot: load HR + LR + borders, build the transition, export PLYs and report.json to --out."""
    from collar.oneshot import AutoBorders, one_shot

    if lr_model is not None and lr_name is not None:
        raise click.UsageError("--lr-name names the model loaded from --lr; with --lr-model there is none to name")

    auto = str(borders_file) == "auto" or inner_from_table is not None
    if borders_file is None and not auto:
        raise click.UsageError("give --borders FILE.geojson, --borders auto or --inner-from-table SCHEMA.TABLE")
    if inner_from_table and borders_file is not None and str(borders_file) != "auto":
        raise click.UsageError("--inner-from-table replaces --borders FILE; give one of them")
    if ids and not inner_from_table:
        raise click.UsageError("--id selects rows of --inner-from-table")
    borders: Path | AutoBorders
    if auto:
        # σ_H, when given, is the LR's height accuracy for the Δz threshold as well as for ε_max
        borders = AutoBorders(_detect_params(sigma_h, close_gap, grow, min_area, outer_margin, min_ring),
                                   inner_from_table, list(ids) or None)
    else:
        assert borders_file is not None
        borders = borders_file
    strategy = _eps_strategy(eps_strategy, eps_max, sigma_h, simplify)
    summary = one_shot(hr_file=hr_file, lr_file=lr_file, borders_file=borders, out_dir=out_dir, srid=srid,
                       hr_name=hr_name, lr_name=lr_name, weight=weight, eps_strategy=strategy, eps_max=eps_max,
                       sigma_h=sigma_h, density_floor=density_floor, dsn=dsn, data_dir=data_dir,
                       tol=_tolerance(snap), lr_model=lr_model, apply=apply)
    click.echo(summary)


@cli.command("demo")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("out/demo"), show_default=True)
@dsn_option
@data_dir_option
def demo(out_dir: Path, dsn: str | None, data_dir: Path | None) -> None:
    """Run the main job on the bundled real sample (Minnesota LiDAR DEM) with the embedded PostGIS."""
    from collar.oneshot import demo as run_demo

    click.echo(run_demo(out_dir, dsn=dsn, data_dir=data_dir))


def main() -> None:
    try:
        cli.main(standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("collar: aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except CollarError as exc:
        click.echo(f"collar: error: {exc.one_line()}", err=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo("collar: interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
