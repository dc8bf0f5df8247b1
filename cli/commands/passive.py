"""`rockwalk passive`: free rocking with C held fixed, conservation figures of both integrators
(adaptive DOP853 and fixed-step RK4 at 1 kHz), optional plots."""

from __future__ import annotations

import math
import time
from pathlib import Path

from cli.commands._foundation import add_object_args, object_and_pose, physics_errors
from cli.common import CliError, emit, progress


def register(sub) -> None:
    p = sub.add_parser("passive", help="free rocking with C fixed: energy drift, constraint "
                       "residual, drift of C, real-time factor")
    add_object_args(p)
    p.add_argument("--periods", type=float, default=10.0, metavar="N",
                   help="number of periods to simulate (default 10)")
    p.add_argument("--dt", type=float, default=1e-3, help="fixed step (s), default 1e-3")
    p.add_argument("--plots", metavar="DIR", help="write PNG plots (angles, energy, G path)")
    p.set_defaults(func=run)


def _figures(fig, wall: float) -> dict:
    return {"period_s": fig.period, "energy_drift_rel": fig.energy_drift_rel,
            "constraint_residual_max": fig.constraint_residual_max, "c_drift_m": fig.c_drift,
            "realtime_factor": fig.sim_time / wall if wall > 0 else float("inf")}


def run(args) -> int:
    from dynamics import passive

    obj, nut, amp = object_and_pose(args)
    if not math.isfinite(args.periods) or not 0 < args.periods <= 10000:
        raise CliError(f"--periods {args.periods} is outside (0, 10000]")
    if not math.isfinite(args.dt) or not 1e-6 <= args.dt <= 0.05:
        raise CliError(f"--dt {args.dt} s is outside [1e-6, 0.05] s")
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

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CliError(f"--plots {out}: cannot create the directory ({e.strerror})") from None
    files = []
    fig, axs = plt.subplots(4, 1, sharex=True, figsize=(8, 9))
    for i, name in ((2, "psi (precession)"), (3, "theta (nutation)"), (4, "phi (spin)")):
        ax = axs[i - 2]
        ax.plot(fa.t, np.degrees(fa.y[:, i]), label="adaptive")
        ax.set_ylabel(f"{name} [deg]")
    axs[3].plot(fa.t, fa.energy - fa.energy[0], label="adaptive")
    axs[3].plot(ff.t, ff.energy - ff.energy[0], label="fixed step", alpha=0.7)
    axs[3].set_ylabel("E - E0 [J]")
    axs[3].set_xlabel("t [s]")
    axs[3].legend()
    fig.suptitle(f"passive rocking of {obj.name}")
    fig.tight_layout()
    p = out / "passive_states.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    files.append(str(p))
    G = np.array([points(obj, q)["G"][:2] for q in fa.y[:, :5]])
    C = points(obj, fa.y[0, :5])["C"]
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(G[:, 0], G[:, 1], label="G")
    ax.plot([C[0]], [C[1]], "k+", label="C'")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend()
    ax.set_title("path of the contact point G")
    p = out / "passive_g_path.png"
    fig.savefig(p, dpi=100)
    plt.close(fig)
    files.append(str(p))
    return files
