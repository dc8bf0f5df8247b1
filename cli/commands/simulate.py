"""`rockwalk simulate`: the gait in closed loop with the 3D DAE, from upright to walking and back
(sim/closedloop.py), with the figures of Fig. 9 and optional plots."""

from __future__ import annotations

import math
from pathlib import Path

from cli.common import CliError, add_json_flag, emit, load_object_arg, parse_xy, progress

SETTINGS = ("single-arm-caging", "single-quad-caging", "dual-arm-cable", "dual-quad-cable")
KEYS = ("steps", "net_forward_m", "forward_per_step_m", "speed_m_s", "amplitude_deg_mean",
        "amplitude_deg_std", "energy_error_rel_rms", "heading_error_deg_max", "fell", "phases",
        "realtime_factor", "slip_ratio", "constraint_residual_max")


def register(sub) -> None:
    p = sub.add_parser("simulate", help="closed-loop rock-and-walk simulation (gait + 3D DAE)")
    p.add_argument("--setting", default="single-arm-caging", choices=SETTINGS)
    p.add_argument("--object", default="large-steel", help="preset name or .toml file")
    p.add_argument("--nutation", type=float, default=20.0, help="nutation target (deg)")
    p.add_argument("--amplitude", type=float, default=40.0, help="spin amplitude (deg)")
    p.add_argument("--steps", type=int, default=300, help="walking steps")
    p.add_argument("--loss", type=float, default=0.04,
                   help="fraction of the oscillation energy lost per free step")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--heading", type=float, help="hold this heading (deg, world x = 0)")
    g.add_argument("--waypoint", help="walk to X,Y (m) and stop there")
    g.add_argument("--circle", type=float, help="follow a circle of this radius (m)")
    p.add_argument("--noise", action="store_true", help="IMU-grade noise on the state")
    p.add_argument("--estimator", nargs="?", const="fused", default=None,
                   choices=("fused", "imu_only", "mocap_only"),
                   help="close the gait through the estimator on emulated IMU and mocap "
                        "(default fused)")
    p.add_argument("--latency-ms", type=float, default=0.0, help="actuation latency (ms)")
    p.add_argument("--tilt-mode", default="model", choices=("model", "y_g"),
                   help="tilt along the model's steepest pumping, or along y_g as the paper")
    p.add_argument("--tilt-time", type=float, default=0.2, help="shortest tilt duration (s)")
    p.add_argument("--friction", type=float, default=0.5, help="friction coefficient at G")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plots", help="write the plots (PNG) into this directory")
    add_json_flag(p)
    p.set_defaults(func=run)


def _check(args) -> None:
    if args.steps < 1:
        raise CliError(f"--steps must be >= 1, got {args.steps}")
    if not 0.0 < args.nutation < 80.0:
        raise CliError(f"--nutation must be in (0, 80) deg, got {args.nutation}")
    if not 0.0 < args.amplitude < 75.0:
        raise CliError(f"--amplitude must be in (0, 75) deg, got {args.amplitude}")
    if not 0.0 <= args.loss < 0.9:
        raise CliError(f"--loss must be in [0, 0.9), got {args.loss}")
    if args.latency_ms < 0:
        raise CliError(f"--latency-ms must be >= 0, got {args.latency_ms}")
    if args.circle is not None and not args.circle > 0:
        raise CliError(f"--circle radius must be > 0, got {args.circle}")
    for name in ("heading", "circle", "tilt_time", "friction"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise CliError(f"--{name.replace('_', '-')} must be finite")


def simulate(args, show_progress: bool = True):
    """Run one closed-loop simulation from parsed arguments; returns (sim, result)."""
    from planner.gait import GaitConfig
    from sim.closedloop import ClosedLoopSim, SimConfig

    _check(args)
    obj = load_object_arg(args.object)
    try:
        gcfg = GaitConfig(nutation=args.nutation, amplitude=args.amplitude, loss_guess=args.loss,
                          tilt_mode=args.tilt_mode, tilt_time=args.tilt_time,
                          friction=args.friction)
        scfg = SimConfig(setting=args.setting, loss=args.loss, latency_ms=args.latency_ms,
                         noise=args.noise, seed=args.seed)
        observer = None
        if args.estimator:
            from sim.estimated import make_estimated_observer

            observer = make_estimated_observer(obj, seed=args.seed, mode=args.estimator)
        sim = ClosedLoopSim(obj, gcfg, scfg, observer=observer)
    except ValueError as e:
        raise CliError(str(e)) from None
    guidance = None
    if args.heading is not None:
        guidance = {"heading": args.heading}
    elif args.waypoint is not None:
        guidance = {"waypoint": parse_xy(args.waypoint)}
    elif args.circle is not None:
        guidance = {"circle": args.circle}
    with progress(show_progress) as bar:
        task = bar.add_task(f"{obj.name} walking", total=args.steps)
        res = sim.run(args.steps, guidance=guidance,
                      progress=lambda k: bar.advance(task, k))
    return sim, res


def run(args) -> int:
    sim, res = simulate(args, show_progress=args.steps >= 50)
    s = res.summary
    out = {k: s[k] for k in KEYS}
    for k in ("waypoint_miss_m", "circle_radius_error_m_rms", "circle_radius_error_m_max",
              "circle_radius_error_m_max_settled",
              "circle_turn_deg", "reasons", "c_spin", "heading_settled_step", "robots",
              "slack_fraction", "tension_max_n", "waypoint_reached"):
        if k in s:
            out[k] = s[k]
    if args.plots:
        from sim.plots import write_plots

        out["plots"] = write_plots(sim, res, Path(args.plots))
    emit(out, args.json, title=f"rockwalk simulate: {args.object}")
    return 0
