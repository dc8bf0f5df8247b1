"""`rockwalk surrogate`: the pymunk planar surrogate of the lateral rocking plane (Fig. 6a):
energy pumped per tilt (eq. 7), cable tensions, slack, slip and lift-off at G."""

from __future__ import annotations

import math

from cli.common import CliError, add_json_flag, emit, load_object_arg, progress


def register(sub) -> None:
    p = sub.add_parser("surrogate", help="tilt sweep in the pymunk planar surrogate: energy "
                       "per tilt, tensions, slack, slip")
    p.add_argument("--setting", default="dual-arm-cable",
                   help="single-arm-caging | single-quad-caging | dual-arm-cable | "
                        "dual-quad-cable (default dual-arm-cable)")
    p.add_argument("--object", default="large-steel", help="preset name or .toml file")
    p.add_argument("--tilt-sweep", default="0.01:0.10:10",
                   help="FIRST:LAST:COUNT tilts u (m), evenly spaced (default 0.01:0.10:10)")
    p.add_argument("--nutation", type=float, default=None,
                   help="nutation (deg); default per setting (Fig. 12/13: 46.4 dual-arm, 55 "
                        "dual-quad)")
    p.add_argument("--angle", type=float, default=None, help="angle between the cables (deg)")
    p.add_argument("--lengths", default=None, help="cable lengths (m), comma separated")
    p.add_argument("--mu", type=float, default=0.6, help="friction coefficient at G")
    p.add_argument("--pre-tilt", type=float, default=0.10,
                   help="offset of C at the end of the step before the tilt (m)")
    p.add_argument("--tilt-time", type=float, default=0.6, help="duration of a tilt (s)")
    p.add_argument("--accel-factor", type=float, default=None,
                   help="instead of --tilt-time: time each tilt so its peak lateral "
                        "acceleration is this multiple of the planner's a_max")
    add_json_flag(p)
    p.set_defaults(func=run)


def parse_sweep(s: str) -> list[float]:
    try:
        a, b, n = s.split(":")
        first, last, count = float(a), float(b), int(n)
    except ValueError:
        raise CliError(f"--tilt-sweep: expected FIRST:LAST:COUNT, e.g. 0.01:0.10:10, got '{s}'"
                       ) from None
    if not (math.isfinite(first) and math.isfinite(last)) or first < 0 or last <= first:
        raise CliError(f"--tilt-sweep: need 0 <= FIRST < LAST, got {first}:{last}")
    if count < 2:
        raise CliError(f"--tilt-sweep: COUNT must be >= 2 for a fit, got {count}")
    if count > 200:
        raise CliError(f"--tilt-sweep: COUNT must be <= 200, got {count}")
    return [first + (last - first) * i / (count - 1) for i in range(count)]


def run(args) -> int:
    from dynamics.object import ObjectError
    from planner.cables import CableError
    from planner.trajectory import MIN_JERK_PEAK_ACC
    from sim.planar.surrogate import PlanarSurrogate, SurrogateConfig, fit_affine

    obj = load_object_arg(args.object)
    tilts = parse_sweep(args.tilt_sweep)
    lengths = None
    if args.lengths:
        try:
            lengths = [float(v) for v in args.lengths.split(",")]
        except ValueError:
            raise CliError(f"--lengths: expected comma-separated numbers, got '{args.lengths}'"
                           ) from None
    if args.accel_factor is not None and not args.accel_factor > 0:
        raise CliError(f"--accel-factor must be > 0, got {args.accel_factor}")
    cfg = SurrogateConfig(setting=args.setting, nutation_deg=args.nutation,
                          angle_deg=args.angle, lengths=lengths, mu=args.mu,
                          pre_tilt=args.pre_tilt, tilt_time=args.tilt_time)
    results = []
    try:
        with progress(not args.json) as bar:
            task = bar.add_task("tilts", total=len(tilts))
            for u in tilts:
                sim = PlanarSurrogate(obj, cfg)
                sim.settle_at_extreme()
                dur = None
                if args.accel_factor is not None and u > 0:
                    a = args.accel_factor * min(sim.wrench_limits())
                    dur = math.sqrt(MIN_JERK_PEAK_ACC * u / a)
                results.append(sim.tilt(u, dur))
                bar.advance(task)
    except (CableError, ObjectError, ValueError) as e:
        raise CliError(str(e)) from None
    gains = [r.energy_gain_j for r in results]
    out = {
        "setting": args.setting, "object": obj.name,
        "nutation_deg": math.degrees(sim.nutation),
        "tilts_m": tilts,
        "energy_gain_j": gains,
        "fit": fit_affine(tilts, gains),
        "min_tension_n": min(r.min_tension_n for r in results),
        "max_tension_n": max(r.max_tension_n for r in results),
        "slack_events": sum(r.slack_events for r in results),
        "slip_events": sum(r.slip_events for r in results),
        "liftoff_events": sum(r.liftoff_events for r in results),
        "max_slip_speed_m_s": max(r.max_slip_speed for r in results),
        "a_max_left": results[0].a_max_left,
        "a_max_right": results[0].a_max_right,
        "peak_accel": [r.peak_accel for r in results],
        "tilt_durations_s": [r.duration_s for r in results],
    }
    emit(out, args.json, title=f"planar surrogate: {args.setting}, {obj.name}")
    return 0
