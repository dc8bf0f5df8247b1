"""`rockwalk report RUN.mcap [--json] [--plots DIR]`: the run's figures from its log alone."""

from __future__ import annotations

from pathlib import Path

from cli.common import CliError, add_json_flag, emit, mcap_arg, plots_dir


def register(sub) -> None:
    p = sub.add_parser("report", help="analyse a run's MCAP log: steps, distance, amplitude, "
                                      "latency, health")
    p.add_argument("log", metavar="RUN.mcap",
                   help="the run's MCAP file (a torn one is read up to its last chunk)")
    p.add_argument("--plots", metavar="DIR",
                   help="also write Fig. 9(a)/(b)-like plots into this directory (made if "
                        "missing)")
    p.add_argument("--full", action="store_true", help="print every field, not just the table")
    p.add_argument("--recover", metavar="OUT",
                   help="first rewrite a torn log (a killed logger's) into a complete OUT, a "
                        "new file, and report on that")
    add_json_flag(p, _keys())
    p.set_defaults(func=run)


def _keys() -> tuple[str, ...]:
    from analysis.report import KEYS

    return tuple(KEYS)


def run(args) -> int:
    from analysis.report import KEYS, analyse, plots

    path = mcap_arg(args.log)
    if args.plots:
        plots_dir(args.plots)
    if args.recover:
        from services.mcaplog import recover

        out = Path(args.recover)
        if out.exists():
            what = "is the log itself" if out.resolve() == path.resolve() else "exists"
            raise CliError(f"--recover {out} {what}; give the name of a new file")
        try:
            rec = recover(path, out)
        except ValueError as e:
            raise CliError(str(e)) from None
        import sys

        print(f"recovered {rec['messages']} messages on {rec['channels']} channels into "
              f"{rec['out']} ({rec['tail']})", file=sys.stderr)
        path = out
    try:
        rep = analyse(path)
    except Exception as e:  # noqa: BLE001 - a file that is not MCAP at all
        raise CliError(f"cannot read {path} as an MCAP log: {e}") from None
    if args.plots:
        rep["plots"] = plots(path, args.plots)
    if args.json or args.full:
        emit(rep, args.json, title=str(path))
    else:  # the outcome first; a torn log said at the top, not only in --json
        head = {"outcome": rep["outcome"], "outcome_reason": rep["outcome_reason"]}
        if not rep["log_complete"]:
            head["log"] = (f"TORN: {', '.join(rep['torn_files'])} without summary (a killed "
                           "logger): figures up to the last complete chunk; --recover OUT "
                           "rewrites it")
        emit(head | {k: rep[k] for k in KEYS if k not in head and k != "robots"}
             | {"robots": list(rep["robots"])}, False, title=str(path))
    return 0
