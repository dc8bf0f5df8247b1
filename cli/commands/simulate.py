"""`rockwalk simulate`: the gait in closed loop with the 3D DAE, from upright to walking and back
(sim/closedloop.py), with the figures of Fig. 9 and optional plots."""

from __future__ import annotations

from pathlib import Path

from cli.common import (
    CliError,
    Parser,
    Range,
    add_json_flag,
    add_object_arg,
    add_setting_arg,
    emit,
    load_object_arg,
    number,
    parse_xy,
    plots_dir,
    progress,
)

# the stride keys (steps .. path_turn_deg) are dynamics.walk's, as `rockwalk report` gives them
KEYS = ("steps", "net_forward_m", "forward_per_step_m", "travel_heading_deg",
        "heading_error_deg", "path_turn_deg", "speed_m_s", "amplitude_deg_mean",
        "amplitude_deg_std", "energy_error_rel_rms", "heading_error_deg_max", "fell", "phases",
        "realtime_factor", "slip_ratio", "constraint_residual_max")
# the gait's envelope (planner.gait.GaitConfig.validate): the nutation above the upright pose
# (3 deg) and below 80 deg, the amplitude below 75 deg
STEPS = Range(1, 100_000, lo_in=True, hi_in=True, integer=True)
NUTATION = Range(3.0, 80.0, "deg")
AMPLITUDE = Range(0.0, 75.0, "deg")
LOSS = Range(0.0, 0.9, lo_in=True)
ANY_DEG = Range(unit="deg")
RADIUS = Range(0.0, None, "m")
LATENCY = Range(0.0, 1000.0, "ms", lo_in=True, hi_in=True)
TILT_TIME = Range(0.0, None, "s")
FRICTION = Range(0.0, None)
SEED = Range(integer=True)


# what a deployment file gives when `--config` is used (these options then stay unset)
FROM_CONFIG = ("setting", "object", "nutation", "amplitude", "tilt_mode", "tilt_time",
               "friction", "loss")


def add_arguments(p) -> None:
    """The options of `rockwalk simulate` (also the source of `table`'s simulate arguments)."""
    p.add_argument("--config", metavar="FILE",
                   help="simulate a deployment file's setting, object, [gait] and team, with "
                        "the rolling loss of its SITL world (sim/worlds/SETTING.toml); then "
                        "--setting, --object, --nutation, --amplitude, --tilt-mode, "
                        "--tilt-time, --friction and --loss must not be given")
    add_setting_arg(p)
    add_object_arg(p)
    number(p, "--nutation", NUTATION, "nutation target theta at phi = 0", default=20.0)
    number(p, "--amplitude", AMPLITUDE, "spin amplitude the gait walks at", default=40.0)
    number(p, "--steps", STEPS, "walking steps", default=300)
    number(p, "--loss", LOSS, "fraction of the oscillation energy lost per free step",
           default=0.04, metavar="FRACTION")
    g = p.add_mutually_exclusive_group()
    number(g, "--heading", ANY_DEG, "hold this heading (from world x, counter-clockwise)",
           default_text="the heading of travel when the walk begins")
    g.add_argument("--waypoint", metavar="X,Y", help="walk to X,Y (m) and stop there")
    number(g, "--circle", RADIUS, "follow a circle of this radius")
    p.add_argument("--noise", action="store_true", help="IMU-grade noise on the state")
    p.add_argument("--estimator", nargs="?", const="fused", default=None,
                   choices=("fused", "imu_only", "mocap_only"),
                   help="close the gait through the estimator on emulated IMU and mocap "
                        "(the flag alone: fused) (default: the true state)")
    number(p, "--latency-ms", LATENCY, "actuation latency", default=0.0)
    p.add_argument("--tilt-mode", default="model", choices=("model", "y_g"),
                   help="tilt along the model's steepest pumping, or along y_g as the paper")
    number(p, "--tilt-time", TILT_TIME, "shortest tilt duration", default=0.2)
    number(p, "--friction", FRICTION, "friction coefficient at G", default=0.5, metavar="MU")
    number(p, "--seed", SEED, "seed of the noise", default=0)
    p.add_argument("--plots", metavar="DIR",
                   help="also write the plots (PNG) into this directory (made if missing)")


def register(sub) -> None:
    p = sub.add_parser("simulate", help="closed-loop rock-and-walk simulation (gait + 3D DAE)")
    add_arguments(p)
    add_json_flag(p, KEYS)
    p.set_defaults(func=run)


def simulate_args(argv: list[str]):
    """The arguments of `rockwalk simulate ARGV`, defaults included, from simulate's own parser
    (so a caller such as `table` cannot drift from it)."""
    p = Parser(prog="rockwalk simulate")
    add_arguments(p)
    add_json_flag(p, KEYS)
    return p.parse_args(argv)


def _from_config(args) -> tuple:
    """(object, GaitConfig, setting, team options, loss) of `--config FILE`."""
    from services.config import ConfigError, load_deployment
    from services.sitl import load_toml, world_file

    given = [k for k in FROM_CONFIG if k in getattr(args, "given", ())]
    if given:
        raise CliError("--config takes " + ", ".join("--" + k.replace("_", "-") for k in given)
                       + " from the deployment file: leave " + ("it" if len(given) == 1
                                                                else "them") + " out")
    try:
        dep = load_deployment(args.config)
        obj, gcfg = dep.load_object(), dep.gait_config()
    except ConfigError as e:
        raise CliError(str(e)) from None
    setting = dep.deployment.setting
    loss = args.loss
    wf = world_file(setting)
    if wf.is_file():
        loss = float(load_toml(wf, "world file").get("world", {}).get("loss", loss))
    return obj, gcfg, setting, dict(dep.deployment.team), loss


def simulate(args, show_progress: bool = True):
    """Run one closed-loop simulation from parsed arguments; returns (sim, result)."""
    from planner.gait import GaitConfig
    from sim.closedloop import ClosedLoopSim, SimConfig

    if args.config:
        obj, gcfg, setting, team, loss = _from_config(args)
    else:
        obj, setting, team, loss = load_object_arg(args.object), args.setting, {}, args.loss
        gcfg = None
    if args.plots:
        plots_dir(args.plots)

    guidance = None
    if args.heading is not None:
        guidance = {"heading": args.heading}
    elif args.waypoint is not None:
        guidance = {"waypoint": parse_xy(args.waypoint)}
    elif args.circle is not None:
        guidance = {"circle": args.circle}
    try:
        gcfg = gcfg or GaitConfig(nutation=args.nutation, amplitude=args.amplitude,
                                  loss_guess=args.loss, tilt_mode=args.tilt_mode,
                                  tilt_time=args.tilt_time, friction=args.friction)
        scfg = SimConfig(setting=setting, loss=loss, latency_ms=args.latency_ms,
                         noise=args.noise, seed=args.seed, team=team)
        observer = None
        if args.estimator:
            from sim.estimated import make_estimated_observer

            observer = make_estimated_observer(obj, seed=args.seed, mode=args.estimator)
        sim = ClosedLoopSim(obj, gcfg, scfg, observer=observer)
    except ValueError as e:
        raise CliError(str(e)) from None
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
