"""`rockwalk table --sitl [--rows NAME ...] [--duration S] [--out DIR] [--json]`: the paper's
experiments (analysis/paper.py) run one after the other through SITL, each on its setting's
field file with only what defines the experiment changed (object, nutation, amplitude, angle
between the cables), and printed beside the paper's figures. Every row's run directory holds
its deployment (experiment.toml), log and report; DIR holds table.json, table.md and
table.png."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from cli.common import CliError, Range, number

ROBOT_TYPES = ("as-configured", "sim")
SITL_ONLY = ("rows", "duration", "out", "robot_type")
SIM_ONLY = ("steps", "loss", "amplitude", "no_moai")


def add_arguments(p) -> None:
    """The --sitl options of `rockwalk table`."""
    from analysis.paper import BY_NAME

    p.add_argument("--sitl", action="store_true",
                   help="run the paper's experiments through SITL (the field files, the real "
                        "drivers against their emulators) instead of the simulation table")
    p.add_argument("--rows", nargs="+", choices=list(BY_NAME), metavar="ROW",
                   help=f"with --sitl: only these rows (of {', '.join(BY_NAME)})")
    number(p, "--duration", Range(0.0, 86400.0, "s", hi_in=True), default_text="each row's",
           help="with --sitl: seconds of walking per row (150; Fig. 11(d): 120)")
    p.add_argument("--out", default="runs/table", metavar="DIR",
                   help="with --sitl: the table's directory, a run directory per row in it")
    p.add_argument("--robot-type", default="as-configured", choices=ROBOT_TYPES,
                   help="with --sitl: as-configured (the field file's robots through their "
                        "emulators) or sim (the emulator-free robot model)")


def refuse_sitl_options(args) -> None:
    """The simulation table takes none of the --sitl options."""
    given = [o for o in SITL_ONLY if o in getattr(args, "given", set())]
    if given:
        raise CliError(f"--{given[0].replace('_', '-')} is an option of `table --sitl`")


def run(args) -> int:
    """Run the picked rows; exit 0 when every row left a report (whatever its outcome: the
    table says it), else 1 with one line naming the rows that did not."""
    from analysis.paper import pick

    given = [o for o in SIM_ONLY if o in getattr(args, "given", set())]
    if given:
        raise CliError(f"--{given[0].replace('_', '-')} is an option of the simulation table, "
                       "not of --sitl")
    if args.duration is not None and not args.duration > 0:
        raise CliError("--duration must be > 0 s")
    try:
        rows = pick(args.rows)
    except ValueError as e:
        raise CliError(str(e)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    from cli.common import progress

    with progress(not args.json) as bar:
        for i, row in enumerate(rows, 1):
            task = bar.add_task(f"[{i}/{len(rows)}] {row.name} ({row.figure})", total=1.0)
            results.append(run_row(row, out / row.name, args.duration, args.robot_type,
                                   lambda f, t=task: bar.update(t, completed=f)))
            bar.update(task, completed=1.0)
            # after every row: an interrupted table keeps the rows it ran
            (out / "table.json").write_text(json.dumps({"rows": results}, indent=1) + "\n")
    doc = {"rows": results}
    (out / "table.md").write_text(markdown(results))
    plot(results, out / "table.png")
    if args.json:
        sys.stdout.write(json.dumps(doc) + "\n")
    else:
        print_table(results)
        print(f"table: {out / 'table.md'} (json: {out / 'table.json'}, plot: "
              f"{out / 'table.png'})")
    failed = [r["name"] for r in results if r["ours"] is None]
    if failed:
        print(f"rockwalk table: no report from row(s) {', '.join(failed)}; see their "
              "launch.log", file=sys.stderr)
        return 1
    return 0


def run_row(row, rowdir: Path, duration: float | None, robot_type: str,
            progress_cb=None) -> dict[str, Any]:
    """One row: its deployment written to rowdir/experiment.toml, run through SITL there."""
    import tomli_w

    from analysis.paper import ours, ratios, row_deployment
    from analysis.report import OK_OUTCOMES
    from cli.commands.sitl import run_sitl
    from services.sitl import SitlError, field_file, load_toml

    rowdir.mkdir(parents=True, exist_ok=True)
    src = field_file(row.setting)
    base = {"name": row.name, "figure": row.figure, "setting": row.setting,
            "what": row.what(), "note": row.note, "paper": dict(row.paper), "run": str(rowdir)}
    try:
        dep = row_deployment(load_toml(src, "deployment file"), row)
    except (SitlError, ValueError) as e:
        raise CliError(f"row {row.name}: {e}") from None
    path = rowdir / "experiment.toml"
    changes = [f"object {row.object}", f"nutation {row.nutation_deg:g}",
               f"amplitude {row.amplitude_deg:g}"]
    changes += [f"angle_deg {row.angle_deg:g}"] if row.angle_deg else []
    changes += [f"{k} {v}" for k, v in row.gait.items()]
    changes += [f"{n} {k} {v}" for n, keys in row.backends.items() for k, v in keys.items()]
    path.write_text(f"# `rockwalk table --sitl` row {row.name} ({row.figure}): {src} with "
                    f"{', '.join(changes)}\n\n" + tomli_w.dumps(dep))
    try:
        rep = run_sitl(str(path), None if robot_type == "as-configured" else robot_type,
                       duration or row.duration_s, rowdir, progress_cb=progress_cb)
    except CliError as e:
        return base | {"ours": None, "ratio": {}, "outcome": "error", "outcome_reason": str(e),
                       "invariants": {}}
    except Exception as e:  # noqa: BLE001 - one row's failure must not lose the others
        import traceback

        (rowdir / "error.txt").write_text(traceback.format_exc())
        return base | {"ours": None, "ratio": {}, "outcome": "error", "invariants": {},
                       "outcome_reason": f"{type(e).__name__}: {e} ({rowdir / 'error.txt'})"}
    w = rep.get("world") or {}
    mine = ours(rep)
    counts = rep["outcome"] in OK_OUTCOMES
    return base | {"ours": mine, "ratio": ratios(row.paper, mine, counts),
                   "outcome": rep["outcome"], "outcome_reason": rep["outcome_reason"],
                   "invariants": {"slip_ratio": rep.get("slip_ratio"),
                                  "constraint_residual_max": rep.get("constraint_residual_max"),
                                  "cable_stretch_max_m": w.get("cable_stretch_max_m")}}


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "-" if v is None else format(v, fmt)


def _cells(r: dict) -> list[str]:
    p, o, q = r["paper"], r["ours"] or {}, r["ratio"]
    amp_p = f"{p['amplitude_deg']:.1f}±{p['amplitude_std_deg']:.1f}"
    amp_o = (f"{o['amplitude_deg']:.1f}±{o['amplitude_std_deg']:.1f}" if o else "-")
    return [r["name"], r["what"], f"{p['forward_per_step_cm']:.2f}",
            _f(o.get("forward_per_step_cm")), _f(q.get("forward_per_step_cm")), amp_p, amp_o,
            _f(q.get("amplitude_deg")), _f(p.get("thrust_pct"), ".1f"),
            _f(o.get("thrust_pct"), ".1f"), _f(o.get("steps"), ".0f"), r["outcome"]]


COLUMNS = ("row", "experiment", "paper cm/step", "ours cm/step", "ratio", "paper ampl",
           "ours ampl", "ratio", "paper thrust %", "ours thrust %", "steps", "outcome")


def print_table(results: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="The paper's experiments in SITL (net forward distance of the contact "
                    "point per step, spin amplitude)")
    for c in COLUMNS:
        t.add_column(c)
    for r in results:
        t.add_row(*_cells(r))
    Console().print(t)
    for r in results:
        if r["outcome"] not in ("walked",):
            print(f"  {r['name']}: {r['outcome_reason']}")


def markdown(results: list[dict]) -> str:
    """The table as Markdown, with each row's run directory and note."""
    lines = ["# The paper's experiments in SITL", "",
             "| " + " | ".join(COLUMNS) + " | run |", "|" + "---|" * (len(COLUMNS) + 1)]
    for r in results:
        lines.append("| " + " | ".join(_cells(r)) + f" | {r['run']} |")
    lines.append("")
    for r in results:
        inv = r.get("invariants") or {}
        extra = [r["outcome_reason"]]
        if inv.get("slip_ratio") is not None:
            extra.append(f"slip ratio {inv['slip_ratio']:.4f}")
        if r["note"]:
            extra.append(r["note"])
        lines.append(f"- {r['name']} ({r['figure']}): " + "; ".join(extra))
    return "\n".join(lines) + "\n"


def plot(results: list[dict], path: Path) -> None:
    """Paper and ours side by side per row: forward distance per step and amplitude."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [r["name"] for r in results]
    x = np.arange(len(names))
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 1.1 * len(names)), 6.5), sharex=True)
    for ax, key, unit in ((axes[0], "forward_per_step_cm", "cm/step"),
                          (axes[1], "amplitude_deg", "deg")):
        paper = [r["paper"][key] for r in results]
        mine = [(r["ours"] or {}).get(key) or 0.0 for r in results]
        ax.bar(x - 0.2, paper, 0.4, label="paper")
        ax.bar(x + 0.2, mine, 0.4, label="rockwalk SITL")
        ax.set_ylabel(f"{key.replace('_', ' ')} ({unit})")
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend()
    axes[1].set_xticks(x, names, rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
