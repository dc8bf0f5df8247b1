"""`rockwalk surrogate`: the pymunk planar surrogate of the lateral rocking plane (Fig. 6a):
energy pumped per tilt (eq. 7), cable tensions, slack, slip and lift-off at G."""

from __future__ import annotations

import math

from cli.common import (
    CliError,
    Range,
    add_json_flag,
    add_object_arg,
    add_setting_arg,
    emit,
    load_object_arg,
    number,
    progress,
)

KEYS = ("setting", "object", "nutation_deg", "tilts_m", "energy_gain_j", "fit",
        "min_tension_n", "max_tension_n", "slack_events", "slip_events", "liftoff_events",
        "max_slip_speed_m_s", "a_max_left", "a_max_right", "peak_accel", "tilt_durations_s")
NUTATION = Range(0.0, 90.0, "deg")
ANGLE = Range(0.0, 180.0, "deg")
MU = Range(0.0, None)
PRE_TILT = Range(0.0, None, "m", lo_in=True)
TILT_TIME = Range(0.0, None, "s")
ACCEL_FACTOR = Range(0.01, 100.0, lo_in=True, hi_in=True)  # 0.01: tilts of ~1 s at 1 cm


def register(sub) -> None:
    p = sub.add_parser("surrogate", help="tilt sweep in the pymunk planar surrogate: energy "
                       "per tilt, tensions, slack, slip")
    add_setting_arg(p, default="dual-arm-cable")
    add_object_arg(p)
    p.add_argument("--tilt-sweep", default="0.01:0.10:10", metavar="FIRST:LAST:COUNT",
                   help="tilts u (m), COUNT (2..200) evenly spaced from FIRST to LAST, "
                        "0 <= FIRST < LAST")
    number(p, "--nutation", NUTATION, "nutation theta",
           default_text="the setting's: 30 single-arm-caging, 35 single-quad-caging, 46.4 "
           "dual-arm-cable (Fig. 12), 55 dual-quad-cable (Fig. 13)")
    number(p, "--angle", ANGLE, "angle between the cables",
           default_text="the setting's: 76.8 dual-arm-cable, 120 dual-quad-cable")
    p.add_argument("--lengths", metavar="M[,M...]", help="cable lengths, > 0 m, comma "
                   "separated: one for every robot or one per robot (default: 1 m each)")
    number(p, "--mu", MU, "friction coefficient at G", default=0.6, metavar="MU")
    number(p, "--pre-tilt", PRE_TILT, "offset of C at the end of the step, before the tilt",
           default=0.10)
    t = p.add_mutually_exclusive_group()
    number(t, "--tilt-time", TILT_TIME, "duration of every tilt (give this or --accel-factor)",
           default=0.6)
    number(t, "--accel-factor", ACCEL_FACTOR, "time each tilt instead so that its peak "
           "lateral acceleration is this multiple of the planner's a_max (give this or "
           "--tilt-time)", metavar="FACTOR")
    add_json_flag(p, KEYS)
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
        if not all(math.isfinite(v) and v > 0 for v in lengths):
            raise CliError(f"--lengths: expected numbers > 0, got '{args.lengths}'")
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
