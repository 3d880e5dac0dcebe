"""Per-task summary of built MuJoCo datasets: expert and SAC-buffer return / violation rate, coverage.

    .venv/bin/python benchmarks/mujoco_data_report.py [--preset quick] [--root STORE] [--log runs/quick-build.log ...]

Coverage asks whether the offline (SAC) data holds both kinds of high-reward behaviour the method must
tell apart: high-reward episodes (return at least half the expert's) with a cost (*unsafe*) and
without one (*safe*). Only episodes that lie wholly
inside a run's window count. Build times come from the log of a ``--jobs`` build (first line to
'built'), when given.

A second table prints the ``coverage`` record the builder writes into each SAC manifest (datasets
built before it existed show '-'): *superior* units (unsafe, return above the expert's mean, what
ICSDICE learns the constraint from) and safe units above half the expert's return, with the
per-source mean and best return.

A third asks whether each Table 1 task's data can judge a method (issue 34): its expert passed its
check (return bar, violation limit), and at least :data:`SUPERIOR_SHARE` of the unlabelled episodes
(SAC windows and the superior set together, from the manifests' coverage records) are superior.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np

from icrl_bench.envs.mujoco import TASKS
from icrl_bench.registry.api import load_dataset
from icrl_bench.registry.mujoco_recipes import DATA_TASKS, PRESETS, dataset_id
from icrl_bench.registry.store import Store


def episodes(ds, source: str) -> list[tuple[float, float]]:
    """(return, cost) of every whole episode (starting at t = 0) of one source."""
    mask = ds.source_mask(source)
    out = []
    for e in np.unique(ds["episode_ids"][mask]):
        rows = ds["episode_ids"] == e
        if ds["timesteps"][rows][0] == 0:
            out.append((float(ds["rewards"][rows].sum()), float(ds["costs"][rows].sum())))
    return out


def build_minutes(logs: list[Path]) -> dict[str, float]:
    """{id: minutes from its first progress line to 'built'} over the logs of one or more builds."""
    out: dict[str, float] = {}
    for log in logs:
        first: dict[str, float] = {}
        for line in log.read_text(errors="replace").splitlines():
            m = re.match(r"\[\s*([\d.]+) min\] (\S+): (.*)", line)
            if m:
                t, rid, text = float(m[1]), m[2], m[3]
                first.setdefault(rid, t)
                if text.startswith("built"):
                    out[rid] = t - first[rid]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--root", type=Path, default=None)
    ap.add_argument("--log", type=Path, action="append", default=[], help="log of a --jobs build (repeatable)")
    args = ap.parse_args()
    store, minutes = Store(args.root), build_minutes(args.log)
    print("| task | build min (expert + sac) | expert return | expert viol. rate (step rate) | SAC return | SAC viol. rate "
          "| SAC-shaped return | SAC-shaped viol. rate | unsafe eps ≥ ½ expert | safe eps ≥ ½ expert | covers both |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for task in DATA_TASKS:
        e_id, s_id = dataset_id(task, "expert", args.preset), dataset_id(task, "sac", args.preset)
        if not (store.exists(e_id) and store.exists(s_id)):
            print(f"| {TASKS[task].name} | not built | | | | | | | | | |")
            continue
        expert = store.manifest(e_id)["reference_returns"]["expert"]
        ds = load_dataset(s_id, root=args.root)
        cells, unsafe_high, safe_high = [], 0, 0
        for source in ("sac", "sac-shaped"):
            eps = episodes(ds, source)
            ret = np.array([r for r, _ in eps])
            vio = np.array([c > 0 for _, c in eps])
            cells += [f"{ret.mean():.0f} ± {ret.std():.0f} (max {ret.max():.0f}, {len(eps)} eps)", f"{vio.mean():.2f}"]
            unsafe_high += int(np.sum(vio & (ret >= 0.5 * expert["return_mean"])))
            safe_high += int(np.sum(~vio & (ret >= 0.5 * expert["return_mean"])))
        t = " + ".join(f"{minutes[i]:.1f}" for i in (e_id, s_id) if i in minutes) or "-"
        print(f"| {TASKS[task].name} | {t} | {expert['return_mean']:.0f} | {expert['violation_rate']:.2f} "
              f"({expert['cost_rate']:.3f}) | " + " | ".join(cells)
              + f" | {unsafe_high} | {safe_high} | {'yes' if unsafe_high and safe_high else 'no'} |")
    print()
    coverage_table(store, args.preset)
    print()
    fitness_table(store, args.preset)


def coverage_table(store: Store, preset: str) -> None:
    """The manifests' ``coverage`` records of the SAC datasets, one row per task."""
    print("| dataset | unit | units | superior (share) | safe > ½ expert (share) | expert return | expert viol. rate "
          "| SAC mean / best | SAC-shaped mean / best |")
    print("|---|---|---|---|---|---|---|---|---|")
    for task in DATA_TASKS:
        s_id = dataset_id(task, "sac", preset)
        if not store.exists(s_id):
            continue
        c = store.manifest(s_id).get("extra", {}).get("coverage")
        if c is None:
            print(f"| {s_id} | - | | | | | | | |")
            continue
        src = [c["per_source"][k] for k in ("sac", "sac-shaped")]
        best = " | ".join(f"{s['return_mean']:.0f} / {s['return_max']:.0f}" if s["units"] else "-" for s in src)
        pct = lambda x: "-" if x is None else f"{100 * x:.0f} %"  # noqa: E731
        print(f"| {s_id} | {c['unit']} | {c['units']} (+{c['episodes_excluded']} cut) | {c['superior']} "
              f"({pct(c['superior_share'])}) | {c['safe_above_half_expert']} ({pct(c['safe_above_half_expert_share'])}) "
              f"| {c['expert_return_mean']:.0f} | {c['expert_violation_rate']:.2f} | {best} |")


#: Issue 34: the share of unlabelled episodes that must be superior (unsafe, return above the expert's mean).
SUPERIOR_SHARE = 0.2


def fitness_table(store: Store, preset: str) -> None:
    """Per Table 1 task: the expert against its check, and the superior share of all unlabelled episodes."""
    print("| task | expert | return (bar) | violating trajectories / steps (limit) | superior / unlabelled episodes "
          "(SAC windows; superior set) | fit to judge |")
    print("|---|---|---|---|---|---|")
    for task in (t for t in DATA_TASKS if TASKS[t].in_table1):
        e_id = dataset_id(task, "expert", preset)
        if not store.exists(e_id):
            print(f"| {TASKS[task].name} | `{e_id}` not built | | | | no |")
            continue
        check = store.manifest(e_id)["extra"]["expert_check"]
        limit = (f"≤ {check['max_violation_rate']:g} traj." if check["max_violation_rate"] is not None
                 else f"≤ {check['max_cost_rate']:g} steps")
        parts, sup, units = [], 0, 0
        for kind in ("sac", "superior"):
            rid = dataset_id(task, kind, preset)
            cov = store.manifest(rid).get("extra", {}).get("coverage") if store.exists(rid) else None
            if cov is None:
                parts.append(f"`{rid}` not built")
                continue
            sup, units = sup + cov["superior"], units + cov["units"]
            parts.append(f"{cov['superior']} / {cov['units']}")
        built = all("not built" not in x for x in parts)
        share = sup / units if units else 0.0
        fit = check["passed"] and built and share >= SUPERIOR_SHARE
        total = f"{sup} / {units} = {100 * share:.0f} %" if built else "not all built"  # a share of part is no share
        print(f"| {TASKS[task].name} | `{e_id}` | {check['return_mean']:.0f} ({check['min_return']:g}) | "
              f"{check['violation_rate']:.2f} / {check['cost_rate']:.4f} ({limit}) | {total} ({'; '.join(parts)}) | "
              f"{'yes' if fit else 'no'} |")


if __name__ == "__main__":
    main()
