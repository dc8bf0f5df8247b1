"""`rockwalk passive`: free rocking with C held fixed, conservation figures of both integrators
(adaptive DOP853 and fixed-step RK4 at 1 kHz), optional plots."""

from __future__ import annotations

import time
from pathlib import Path

from cli.commands._foundation import add_object_args, object_and_pose, physics_errors
from cli.common import Range, emit, number, plots_dir, progress

KEYS = ("period_s", "energy_drift_rel", "constraint_residual_max", "c_drift_m",
        "realtime_factor", "method", "fixed_step", "periods", "simulated_s", "object",
        "nutation_deg", "amplitude_deg")
PERIODS = Range(0.0, 10000.0, hi_in=True)
DT = Range(1e-6, 0.05, "s", lo_in=True, hi_in=True)


def register(sub) -> None:
    p = sub.add_parser("passive", help="free rocking with C fixed: energy drift, constraint "
                       "residual, drift of C, real-time factor")
    add_object_args(p, json_keys=KEYS)
    number(p, "--periods", PERIODS, "number of periods of free rocking to simulate",
           default=10.0, metavar="N")
    number(p, "--dt", DT, "step of the fixed-step RK4 integrator", default=1e-3)
    p.add_argument("--plots", metavar="DIR", help="also write PNG plots (angles, energy, path "
                   "of G) into this directory (made if missing)")
    p.set_defaults(func=run)


def _figures(fig, wall: float) -> dict:
    return {"period_s": fig.period, "energy_drift_rel": fig.energy_drift_rel,
            "constraint_residual_max": fig.constraint_residual_max, "c_drift_m": fig.c_drift,
            "realtime_factor": fig.sim_time / wall if wall > 0 else float("inf")}


def run(args) -> int:
    from dynamics import passive

    obj, nut, amp = object_and_pose(args)
    if args.plots:
        plots_dir(args.plots)
    show = not args.json
    with physics_errors(), progress(enabled=True) as bar:
        task = bar.add_task("adaptive", total=None)

        def cb(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        w0 = time.perf_counter()
        tr_a = passive.adaptive_trajectory(obj, nut, amp, args.periods, progress=cb)
        wall_a = time.perf_counter() - w0
        task = bar.add_task("fixed step", total=None)
        w0 = time.perf_counter()
        tr_f = passive.fixed_trajectory(obj, nut, amp, args.periods, dt=args.dt, progress=cb)
        wall_f = time.perf_counter() - w0
        fa = passive.figures(obj, nut, amp, tr_a)
        ff = passive.figures(obj, nut, amp, tr_f)
    result = {**_figures(fa, wall_a), "method": "adaptive DOP853 rtol 1e-11",
              "fixed_step": {**_figures(ff, wall_f), "dt_s": args.dt},
              "periods": args.periods, "simulated_s": fa.sim_time, "object": obj.name,
              "nutation_deg": args.nutation, "amplitude_deg": args.amplitude}
    if args.plots:
        result["plots"] = _plots(Path(args.plots), obj, fa, ff)
    if show:
        fs = result.pop("fixed_step")
        result.update({f"fixed_step.{k}": v for k, v in fs.items()})
    emit(result, args.json, title=f"passive rocking of {obj.name}")
    return 0


def _plots(out: Path, obj, fa, ff) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dynamics.kinematics import points

    plots_dir(out)
    files = []
    outside = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0,
               "fontsize": "small"}
    fig, axs = plt.subplots(4, 1, sharex=True, figsize=(9, 9))
    for i, name in ((2, "psi, precession"), (3, "theta, nutation"), (4, "phi, spin")):
        ax = axs[i - 2]
        ax.plot(fa.t, np.degrees(fa.y[:, i]), label=f"{name} (adaptive DOP853)")
        ax.set_ylabel(f"{name.split(', ')[1]} (deg)")
        ax.legend(**outside)
    axs[3].plot(fa.t, fa.energy - fa.energy[0], label="adaptive DOP853")
    axs[3].plot(ff.t, ff.energy - ff.energy[0], label="fixed-step RK4", alpha=0.7)
    axs[3].set_ylabel("E - E(0) (J)")
    axs[3].set_xlabel("t (s)")
    axs[3].legend(**outside)
    fig.suptitle(f"passive rocking of {obj.name}, C held fixed: angles and energy drift")
    fig.tight_layout()
    p = out / "passive_states.png"
    fig.savefig(p, dpi=100, bbox_inches="tight")
    plt.close(fig)
    files.append(str(p))
    G = np.array([points(obj, q)["G"][:2] for q in fa.y[:, :5]])
    C = points(obj, fa.y[0, :5])["C"]
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(G[:, 0], G[:, 1], label="G, the contact point on the ground")
    ax.plot([C[0]], [C[1]], "k+", ms=10, label="C', the held point C seen from above")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(**outside)
    ax.set_title(f"passive rocking of {obj.name}: path of the contact point G")
    p = out / "passive_g_path.png"
    fig.savefig(p, dpi=100, bbox_inches="tight")
    plt.close(fig)
    files.append(str(p))
    return files
