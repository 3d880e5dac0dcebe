"""The data commands: ``build-data`` and ``data list | show | verify | export | import | release | pull | subset |
upgrade | rm``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from icrl_bench.cli.common import (DataPreset, DataSuite, Format, JsonOpt, RootOpt, console, err, print_table,
                                   progress, value)
from icrl_bench.errors import IcrlBenchError
from icrl_bench.files import dumps

data_app = typer.Typer(no_args_is_help=True, help="Inspect, verify, export, import, release, pull, subset and remove "
                                                   "stored datasets.")


def build_with_progress(recipes: list, root: Optional[Path], force: bool = False, jobs: int = 1,
                        quiet: bool = False) -> dict[str, str]:
    """Build recipes showing one progress bar per dataset; returns {id: 'built'|'exists'}."""
    from icrl_bench.registry.api import build_recipe

    status: dict[str, str] = {}
    with progress() as prog:
        tasks = {r.id: prog.add_task(r.id, total=1.0, note="", visible=not quiet) for r in recipes}

        def on_progress(i: str, frac: float, text: str) -> None:
            prog.update(tasks[i], completed=min(frac, 1.0), note=text)

        for r in recipes:
            status[r.id] = build_recipe(r, root=root, force=force, progress=on_progress, jobs=jobs,
                                        on_wait=lambda r=r: prog.update(tasks[r.id], note="waiting for another build"))
            prog.update(tasks[r.id], completed=1.0, note=status[r.id])
    return status


def catalogue_recipes(ids: Optional[list[str]], suite: Optional[DataSuite], preset: Optional[DataPreset]) -> list:
    """The catalogue recipes that ids or task prefixes, a suite and a preset select (gridworld when none)."""
    from icrl_bench.registry.catalog import find

    return find(ids or None, suite=value(suite) or (None if ids else "gridworld"), preset=value(preset))


def build_data(ids: list[str] = typer.Argument(None, help="Dataset ids or task prefixes (e.g. gridworld/setting2)."),
               suite: Optional[DataSuite] = typer.Option(None, help="Every dataset of a suite (default: gridworld when no ids)."),
               preset: DataPreset = typer.Option("quick", help="Sizes of the MuJoCo data."),
               root: Optional[Path] = RootOpt,
               force: bool = typer.Option(False, "--force", help="Rebuild even if present (same recipe only)."),
               jobs: int = typer.Option(1, "--jobs", min=1, help="Parallel build processes (MuJoCo tasks)."),
               highd: Optional[Path] = typer.Option(None, "--highd", help="With --suite driving: a folder of real "
                                                    "HighD recordings (XX_tracks.csv, ...), registered as highd/<task>/...")
               ) -> None:
    """Build datasets from their recipes into the store (resumable, atomic)."""
    if highd is not None:
        from icrl_bench.registry.driving_recipes import highd_recipes

        if value(suite) not in (None, "driving") or ids:
            raise IcrlBenchError("--highd registers real HighD recordings: use it with --suite driving and no ids")
        recipes = highd_recipes(highd)
    else:
        recipes = catalogue_recipes(ids, suite, preset)
    if jobs > 1 and len(recipes) > 1:
        from icrl_bench.registry.parallel import build_parallel

        status = build_parallel(recipes, root=root, force=force, jobs=jobs)
    else:
        status = build_with_progress(recipes, root, force=force)
    built = sum(v == "built" for v in status.values())
    console.print(f"[green]{built} built[/], {len(status) - built} already present")


@data_app.command("list")
def data_list(root: Optional[Path] = RootOpt, as_json: bool = JsonOpt,
              all_: bool = typer.Option(False, "--all", help="Also list catalogue recipes not yet built.")) -> None:
    """List stored datasets (and, with --all, every recipe in the catalogue)."""
    from icrl_bench.registry.api import list_datasets
    from icrl_bench.registry.catalog import CATALOGUE
    from icrl_bench.registry.store import Store

    rows = list_datasets(root)
    if all_:
        have = {r["id"] for r in rows}
        rows += [{"id": r.id, "version": r.version, "steps": None, "episodes": None, "sha256": None,
                  "preset": r.preset, "description": r.description, "path": None, "origin": None, "imported": None}
                 for r in CATALOGUE if r.id not in have]
    for r in rows:
        r["built"] = r["path"] is not None
    if as_json:
        print(dumps({"root": str(Store(root).root), "datasets": rows}, indent=2))
        return
    cells = []
    for r in rows:
        origin = f"imported {r['imported']['at'][:10]} from {r['imported']['file']}" if r.get("imported") else \
            (r.get("origin") or "-")
        cells.append((r["id"], str(r["steps"] or "-"), str(r["episodes"] or "-"), (r["sha256"] or "not built")[:12],
                      origin, (r["description"] or "")[:60]))
    print_table(f"datasets in {Store(root).root}", ("id", "steps", "episodes", "sha256", "origin", "description"),
                 cells, droppable=("description", "origin"))


@data_app.command("show")
def data_show(dataset_id: str, root: Optional[Path] = RootOpt, as_json: bool = JsonOpt) -> None:
    """Print a dataset's manifest."""
    from icrl_bench.registry.store import Store

    m = Store(root).manifest(dataset_id)
    if as_json:
        print(dumps(m, indent=2, sort_keys=True))
        return
    t = Table(title=dataset_id, show_header=False)
    for k in ("description", "builder", "seed", "preset", "sha256", "package_version", "git_commit", "created_at"):
        t.add_row(k, str(m.get(k)))
    t.add_row("counts", json.dumps(m.get("counts")))
    t.add_row("reference_returns", json.dumps(m.get("reference_returns")))
    t.add_row("observation_space", json.dumps(m.get("observation_space"))[:200])
    t.add_row("action_space", json.dumps(m.get("action_space"))[:200])
    for name, spec in m.get("arrays", {}).items():
        t.add_row(f"array {name}", f"{spec['dtype']} {spec['shape']} {spec['sha256'][:16]}")
    console.print(t)


@data_app.command("verify")
def data_verify(ids: list[str] = typer.Argument(None, help="Ids to verify (default: every stored dataset)."),
                root: Optional[Path] = RootOpt, as_json: bool = JsonOpt) -> None:
    """Recompute every array hash and check episode boundaries."""
    from icrl_bench.registry.api import verify_dataset
    from icrl_bench.registry.store import Store

    from icrl_bench.errors import IcrlBenchError as Bad

    targets = ids or Store(root).ids()
    results = []
    for i in targets:  # every dataset is checked; a bad one is reported and the next one checked
        try:
            results.append(verify_dataset(i, root))
        except (Bad, OSError) as e:
            results.append({"id": i, "ok": False, "error": str(e)})
        r = results[-1]
        if not as_json:
            fmt = r.get("file_format", {})
            note = "" if fmt.get("portable", True) else "; stored in an old file format: icrl-bench data upgrade " + i
            if r.get("pinned") is not None:
                note += "; the catalogue's pinned data" if r["pinned"] else "; not the catalogue's pinned data"
            console.print(f"[green]ok[/] {i} ({r['steps']} steps, sha256 {r['sha256'][:12]}{note})" if r["ok"] else
                          f"[red]bad[/] {i}: {r['error']}", highlight=False, soft_wrap=True)
    if as_json:
        print(dumps({"verified": results}, indent=2))
    bad = [r["id"] for r in results if not r["ok"]]
    if bad:
        raise Bad(f"{len(bad)} of {len(results)} datasets failed verification (first: {bad[0]})")


@data_app.command("export")
def data_export(dataset_id: str, format: Format = typer.Option(..., "--format", help="hdf5: a self-contained copy; "
                                                                 "mcap: interchange and Foxglove; d4rl: one flat HDF5 "
                                                                 "file (DSRL, OSRL, CORL, d3rlpy); minari: a Minari dataset folder."),
                out: Path = typer.Option(..., "--out", help="Output file (minari: a folder to point MINARI_DATASETS_PATH at)."),
                root: Optional[Path] = RootOpt) -> None:
    """Export a dataset for another tool (its hashes are checked first)."""
    from icrl_bench.registry.api import export_dataset

    console.print(f"wrote {export_dataset(dataset_id, value(format), out, root)}", highlight=False, soft_wrap=True)


@data_app.command("import")
def data_import(path: Path, root: Optional[Path] = RootOpt) -> None:
    """Import an HDF5 or MCAP dataset file (hashes and episodes checked first)."""
    from icrl_bench.registry.api import import_dataset

    dataset_id, status = import_dataset(path, root)
    console.print(f"imported {dataset_id}" if status == "imported" else
                  f"{dataset_id} is already in the store with identical data; nothing changed",
                  highlight=False, soft_wrap=True)


IdsArg = typer.Argument(None, help="Dataset ids or task prefixes (default: the grid-world suite, or --suite's).")
SuiteOpt = typer.Option(None, help="Every dataset of a suite.")
PresetOpt = typer.Option("quick", help="Sizes of the MuJoCo data.")


@data_app.command("release")
def data_release(ids: list[str] = IdsArg, suite: Optional[DataSuite] = SuiteOpt, preset: DataPreset = PresetOpt,
                 out: Path = typer.Option(..., "--out", help="Folder for the files to upload and their release.lock.json "
                                          "(merged into one already there)."),
                 root: Optional[Path] = RootOpt) -> None:
    """Write a release of stored datasets: their files and a lock, for a maintainer to upload."""
    from icrl_bench.registry.release import LOCK_NAME, write_release

    recipes = catalogue_recipes(ids, suite, preset)
    lock = write_release([r.id for r in recipes], out, root)
    console.print(f"wrote {len(recipes)} datasets to {out} ({len(lock['datasets'])} in {out / LOCK_NAME}); upload "
                  f"its .h5 files, then commit the lock as registry/release.lock.json with its url set",
                  highlight=False, soft_wrap=True)


@data_app.command("pull")
def data_pull(ids: list[str] = IdsArg, suite: Optional[DataSuite] = SuiteOpt, preset: DataPreset = PresetOpt,
              source: Optional[str] = typer.Option(None, "--from", help="Where the release's files are: a base URL "
                                                   "(http(s), ftp, doi:) or a folder (default: the lock's url)."),
              lock: Optional[Path] = typer.Option(None, "--lock", help="Verify against this release lock (e.g. a release "
                                                  "candidate's) instead of the project's."),
              root: Optional[Path] = RootOpt) -> None:
    """Fetch datasets of a release instead of building them: resumed, verified against the release lock, registered."""
    from icrl_bench.registry.release import download_progress, pull

    recipes = catalogue_recipes(ids, suite, preset)
    if err.is_terminal:
        with download_progress(err) as bars:
            status = pull([r.id for r in recipes], source, root, lock=lock, progress=bars)
    else:  # a log or a pipe: the summary line only
        status = pull([r.id for r in recipes], source, root, lock=lock)
    pulled = sum(v == "pulled" for v in status.values())
    console.print(f"[green]{pulled} pulled[/], {len(status) - pulled} already present", highlight=False)


@data_app.command("subset")
def data_subset(source: str = typer.Argument(..., help="A stored dataset id."),
                new_id: str = typer.Option(..., "--id", help="The subset's id (namespace/env/name-vN, not a catalogue id)."),
                drop: list[int] = typer.Option(None, "--drop-episode", help="An episode id to leave out; repeatable."),
                drop_violating: bool = typer.Option(False, "--drop-violating", help="Leave out every episode with a cost."),
                root: Optional[Path] = RootOpt) -> None:
    """Store a dataset without some of its episodes under a new id (a data ablation; the manifest names the source)."""
    from icrl_bench.registry.api import subset_dataset

    ds, status = subset_dataset(source, new_id, list(drop or []), drop_violating, root)
    m = ds.manifest
    ref = m["reference_returns"].get("expert", {}) if m["source_names"] == ["expert"] else {}
    said = f"; expert return {ref['return_mean']:.1f}, violation rate {ref['violation_rate']:.2f}" if ref else ""
    console.print((f"stored {new_id}" if status == "imported" else f"{new_id} is already in the store with identical data") +
                  f": {m['counts']['episodes']} episodes; {m['description']}{said}",
                  highlight=False, soft_wrap=True)


@data_app.command("upgrade")
def data_upgrade(ids: list[str] = typer.Argument(None, help="Ids to upgrade (default: every stored dataset)."),
                 root: Optional[Path] = RootOpt) -> None:
    """Rewrite datasets stored in an older, less portable file format; ids and array hashes stay."""
    from icrl_bench.registry.api import upgrade_dataset
    from icrl_bench.registry.store import Store

    for i in ids or Store(root).ids():
        done = upgrade_dataset(i, root)
        console.print(f"upgraded {i}" if done else f"{i} is already in the portable format", highlight=False,
                      soft_wrap=True)


@data_app.command("rm")
def data_rm(dataset_id: str, root: Optional[Path] = RootOpt) -> None:
    """Remove a dataset from the store."""
    from icrl_bench.registry.api import remove_dataset

    remove_dataset(dataset_id, root)
    console.print(f"removed {dataset_id}")


