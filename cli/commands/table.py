"""`rockwalk table`: the Fig. 9(c) table (single-arm rock and walk on the lab floor) from the
closed-loop simulation, side by side with the paper's measured figures; `--sitl`: the paper's
experiments of Sec. VII (Figs. 9(c), 11(d), 12(e), 13(c)) run through SITL on the field files
(cli/commands/table_sitl.py)."""

from __future__ import annotations

from analysis.paper import FIG9C
from cli.commands import table_sitl
from cli.commands.simulate import AMPLITUDE, LOSS, simulate, simulate_args
from cli.common import Range, add_json_flag, emit, number, progress

KEYS = ("rows", "eq7_fit")
ROW_KEYS = ("object", "nutation_deg", "loss", "steps", "sim_forward_per_step_cm",
            "sim_amplitude_deg", "sim_amplitude_std_deg", "sim_net_forward_m", "fell",
            "paper_forward_per_step_cm")
STEPS = Range(4, 100_000, lo_in=True, hi_in=True, integer=True)  # dynamics.walk.MIN_STEPS

# Fig. 9(c): (object, nutation deg) -> (net forward per step cm, amplitude deg mean, std)
PAPER = {k: v[:3] for k, v in FIG9C.items()}
# Sec. VII-F1b: the moai replica, nutation 15 deg, amplitude 20 deg, 15 % loss per step:
# 4.1 cm per step predicted by the paper's model (not a measurement)
MOAI = ("moai", 15.0, 20.0, 0.15, 4.1)


def register(sub) -> None:
    p = sub.add_parser("table", help="Fig. 9(c) table from simulation next to the paper's")
    number(p, "--steps", STEPS, "walking steps per row (each row is a `rockwalk simulate`)",
           default=60)
    number(p, "--loss", LOSS, "fraction of the oscillation energy lost per free step (the "
           "moai row: 0.15, as the paper's prediction)", default=0.04, metavar="FRACTION")
    number(p, "--amplitude", AMPLITUDE, "spin amplitude the gait walks at (the moai row: 20)",
           default=40.0)
    p.add_argument("--no-moai", action="store_true", help="leave the moai row out")
    table_sitl.add_arguments(p)
    add_json_flag(p, KEYS, note="; with --sitl: rows")
    p.set_defaults(func=run)


def _row(obj: str, nutation: float, amplitude: float, loss: float, steps: int) -> dict:
    ns = simulate_args(["--setting", "single-arm-caging", "--object", obj,
                        "--nutation", repr(nutation), "--amplitude", repr(amplitude),
                        "--steps", str(steps), "--loss", repr(loss)])
    _, res = simulate(ns, show_progress=False)
    s = res.summary
    return {"object": obj, "nutation_deg": nutation, "loss": loss, "steps": s["steps"],
            "sim_forward_per_step_cm": 100 * s["forward_per_step_m"],
            "sim_amplitude_deg": s["amplitude_deg_mean"],
            "sim_amplitude_std_deg": s["amplitude_deg_std"],
            "sim_net_forward_m": s["net_forward_m"], "fell": s["fell"]}


def eq7_fits() -> list[dict]:
    """Fig. 7 in the model: energy change per step vs a small tilt along y_g (<= 3 cm, the
    paper's small-tilt regime) for large-steel at amplitude 30 deg, fitted by eq. 7's affine
    law; R^2 says how affine it is."""
    from dynamics.object import PRESETS
    from planner.pumping import pumping_fit

    out = []
    for nut in (20.0, 25.0, 30.0, 35.0):
        f = pumping_fit(PRESETS["large-steel"], nut, 30.0, tilt_time=0.6, u_max=0.03, n=7)
        out.append({"object": "large-steel", "nutation_deg": nut, "amplitude_deg": 30.0,
                    "tilt_time_s": 0.6, "kappa_j_per_m": f["kappa_j_per_m"], "c_j": f["c_j"],
                    "r2": f["r2"]})
    return out


def run(args) -> int:
    if args.sitl:
        return table_sitl.run(args)
    table_sitl.refuse_sitl_options(args)
    rows = []
    cases = [("large-steel", 20.0), ("large-steel", 25.0), ("large-steel", 30.0),
             ("medium-steel", 20.0), ("medium-steel", 25.0), ("medium-steel", 30.0),
             ("small-steel", 20.0), ("small-steel", 25.0), ("small-steel", 30.0)]
    with progress(not args.json) as bar:
        task = bar.add_task("Fig. 9(c) rows", total=len(cases) + (0 if args.no_moai else 1))
        for obj, nut in cases:
            r = _row(obj, nut, args.amplitude, args.loss, args.steps)
            paper = PAPER.get((obj, nut))
            r["paper_forward_per_step_cm"] = paper[0] if paper else None
            r["paper_amplitude_deg"] = paper[1] if paper else None
            r["paper_amplitude_std_deg"] = paper[2] if paper else None
            rows.append(r)
            bar.advance(task)
        if not args.no_moai:
            name, nut, amp, loss, pred = MOAI
            r = _row(name, nut, amp, loss, args.steps)
            r["paper_forward_per_step_cm"] = None
            r["paper_predicted_forward_per_step_cm"] = pred
            rows.append(r)
            bar.advance(task)
    fits = eq7_fits()
    if args.json:
        emit({"rows": rows, "eq7_fit": fits}, True)
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title="Fig. 9(c): net forward distance per step, simulation vs paper")
    for col in ("object", "theta", "sim cm/step", "paper cm/step", "sim ampl", "paper ampl",
                "fell"):
        t.add_column(col)
    for r in rows:
        pp = r.get("paper_forward_per_step_cm") or r.get("paper_predicted_forward_per_step_cm")
        pa = r.get("paper_amplitude_deg")
        t.add_row(r["object"], f"{r['nutation_deg']:.0f}", f"{r['sim_forward_per_step_cm']:.2f}",
                  "-" if pp is None else f"{pp:.2f}",
                  f"{r['sim_amplitude_deg']:.1f}±{r['sim_amplitude_std_deg']:.1f}",
                  "-" if pa is None else f"{pa:.1f}±{r['paper_amplitude_std_deg']:.1f}",
                  str(r["fell"]))
    Console().print(t)
    t2 = Table(title="eq. 7 in the model: energy change per step vs tilt (large-steel)")
    for col in ("theta", "kappa (J/m)", "c (J)", "R^2"):
        t2.add_column(col)
    for f in fits:
        t2.add_row(f"{f['nutation_deg']:.0f}", f"{f['kappa_j_per_m']:.3f}", f"{f['c_j']:.2e}",
                   f"{f['r2']:.5f}")
    Console().print(t2)
    return 0
