"""The outcome of a run (analysis.report.judge) from logs whose content is known: a walk, one
that goes backwards or sideways, an abort, a stall, a short amplitude, the fresh-machine failure
of a silent planner and landed vehicles, a vehicle left in the air, a planner that restarted,
a fall, a torn log; and `rockwalk report` puts the outcome first."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from analysis.report import OUTCOMES, analyse, judge, markdown
from services import messages as m
from services.mcaplog import McapLog

PERIOD = 0.9


def write_run(path, *, steps: int = 20, step_m: float = 0.01, heading_deg: float = 90.0,
              command_deg: float | None = 90.0, phases: tuple = ("IDLE", "TIP_FORWARD",
                                                                  "SWING_UP", "WALK", "STOP",
                                                                  "RAISE", "IDLE"),
              reasons: tuple = (), stall: dict | None = None, amplitude: float = 40.0,
              setpoint: float = 40.0, vehicles: dict | None = None, gap: tuple | None = None,
              planner_pids: tuple = (1,), fell: bool = False,
              arm_tail: tuple | None = None, held: bool = False, slide: float = 0.0,
              stretch: float = 0.0, circle: tuple | None = None) -> None:
    """A SITL-like log: the gait's status through `phases` (2 s each, TIP_FORWARD 4 s, WALK as
    long as its steps),
    WALK step events, the truth of G zigzagging `step_m` per step toward `heading_deg`,
    setpoints and robot states (vehicles: id -> (armed, in_air) at the end, flown before;
    otherwise one arm, ok; arm_tail = (ok, mode, commanded): its last second, with setpoints
    to the end or, not commanded, none after the last 1.5 s), setpoints silent for
    gap = (phase, seconds) from 0.1 s into the phase; the world's contact path `slide` longer
    than the arc its rim rolled; its C `stretch` m beyond its cables from half-way on;
    circle = (radius, turn deg per step, radial offset): the gait steers along a circle about
    the origin and the world's C' goes round it that far out."""
    log = McapLog(path, flush_s=0.0)
    ns = [1_000_000_000]

    def put(key, msg):
        ns[0] += 1
        log.write_bus(key, m.encode(msg), ns[0])

    spans, t = [], 0.0
    for ph in phases:
        d = steps * PERIOD + 2 * PERIOD if ph == "WALK" else 4.0 if ph == "TIP_FORWARD" \
            else 2.0
        spans.append((ph, t, t + d))
        t += d
    t_end = t
    w0 = next((a for ph, a, _ in spans if ph == "WALK"), None)
    ends = [] if w0 is None else [w0 + PERIOD * (k + 1) for k in range(steps)]
    h = math.radians(heading_deg)
    u, nrm = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    guidance = None if command_deg is None else {
        "mode": "heading", "heading": math.radians(command_deg), "origin": [0.0, 0.0],
        "target": [0.0, 0.0], "radius": 0.0, "direction": 1, "tolerance": 0.05}
    if circle is not None:
        guidance = {"mode": "circle", "heading": 0.0, "origin": [0.0, 0.0],
                    "target": [0.0, 0.0], "radius": circle[0], "direction": 1,
                    "tolerance": 0.05}
    shown: list[str] = []
    for ph, a, b in spans:
        shown.append(ph)
        data = {"phases": list(shown), "reasons": list(reasons) if ph == "ABORT" else [],
                "guidance": guidance if ph in ("WALK", "STOP", "RAISE", "ABORT") else None,
                "amplitude_setpoint_deg": setpoint, "walk_steps": 0,
                "friction_peak": 0.05 * len(shown),  # the planner's, growing phase by phase
                "stall": stall if ph in ("WALK", "STOP", "RAISE", "IDLE") and shown.count(
                    "WALK") else None}
        for tt in np.arange(a, b, 0.5):
            put("rw/1/gait/status", m.GaitStatusMsg(t_meas=float(tt), phase=ph, data=data))
    if "ABORT" in phases and reasons:  # the gait's abort event, as the planner publishes it
        i = phases.index("ABORT")
        t_ab = next(a for ph, a, _ in spans if ph == "ABORT")
        put("rw/1/gait/event", m.GaitEventMsg(t_meas=t_ab, kind="abort", phase="ABORT",
                                              data={"phase": phases[i - 1],
                                                    "reason": reasons[0]}))
    for k, te in enumerate(ends):
        rec = {"t": te, "step": k, "phase": "WALK", "side": 1 if k % 2 else -1,
               "extreme": math.radians(amplitude), "energy": 0.3, "tilt": 0.02, "steer": 0.0,
               "heading": h, "heading_error": 0.0, "c": [0.0, 0.0, 1.4]}
        put("rw/1/gait/event", m.GaitEventMsg(t_meas=te, kind="step", step=k, phase="WALK",
                                              data=rec))
    for tt in np.arange(0.0, t_end, 0.01):  # G: advances in WALK, zigzags 0.15 m either side
        k = 0.0 if w0 is None else min(max((tt - w0) / PERIOD, 0.0), steps + 2.0)
        s = k % 1.0
        side = (-1.0) ** int(k)
        gxy = step_m * k * u + side * 0.15 * math.cos(math.pi * s) * nrm
        th = math.radians(85.0 if fell and tt > t_end - 1.0 else 20.0)
        c = [0.0, 0.0, 1.4]
        if circle is not None:
            a = math.radians(circle[1] * k)
            c = [(circle[0] + circle[2]) * math.cos(a), (circle[0] + circle[2]) * math.sin(a),
                 1.4]
        put("rw/1/sim/truth", m.SimTruthMsg(
            t_meas=float(tt), q=[0.0, 0.0, 0.0, th, 0.0], qd=[0.0] * 5,
            G=[float(gxy[0]), float(gxy[1]), 0.0], D=[0.0, 0.0, 0.3], C=c,
            fell=bool(fell and tt > t_end - 1.0), rim_arc_m=0.3 * float(tt),
            contact_path_m=0.3 * (1.0 + slide) * float(tt),
            cable_stretch_max_m=stretch if tt > t_end / 2 else 0.0))
    robots = vehicles or {"arm0": None}
    seq = 0
    for tt in np.arange(0.0, t_end, 0.02):
        ph = next(p for p, a, b in spans if a <= tt < b)
        silent = gap is not None and ph == gap[0] and 0.1 <= tt - next(
            a for p, a, _ in spans if p == gap[0]) < 0.1 + gap[1]
        shutdown = arm_tail is not None and not arm_tail[2] and tt > t_end - 1.5
        silent = silent or shutdown
        seq += 0 if silent else 1
        for rid, end in robots.items():
            if not silent:
                put(f"rw/1/robot/{rid}/setpoint", m.SetpointMsg(
                    t_meas=float(tt), robot_id=rid, position=[0.0, 0.0, 1.4],
                    velocity=[0.0] * 3, acceleration=[0.0] * 3, deadline=float(tt) + 0.05,
                    t_pub=float(tt), seq=seq, phase=ph))
            extra = {"holding": held and ph not in ("IDLE",)}
            if arm_tail is not None and tt > t_end - 1.0:
                extra |= {"ok": arm_tail[0], "mode": arm_tail[1]}
            if end is not None:  # a vehicle: flying until the last second, then as given
                last = tt > t_end - 1.0
                extra |= {"thrust_pct": 27.0, "armed": end[0] if last else True,
                          "in_air": end[1] if last else True}
            put(f"rw/1/robot/{rid}/state", m.RobotStateMsg(
                t_meas=float(tt), robot_id=rid, position=[0.0, 0.0, 1.4], velocity=[0.0] * 3,
                sp_seq=seq, sp_t_meas=float(tt), sp_t_recv=float(tt) + 0.002, **extra))
    for i, pid in enumerate(planner_pids):
        put("rw/1/health/planner", m.HealthMsg(t_meas=float(i), service="planner",
                                               kind="planner", state="ready", pid=pid,
                                               uptime_s=1.0))
    log.close()


def outcome(tmp_path, **kw) -> dict:
    d = tmp_path / f"run{len(list(tmp_path.iterdir()))}"  # a log of its own per call
    d.mkdir()
    p = d / "run.mcap"
    write_run(p, **kw)
    r = analyse(p)
    assert r["outcome"] in OUTCOMES
    return r


def test_a_straight_walk_walked(tmp_path) -> None:
    r = outcome(tmp_path)
    assert r["outcome"] == "walked", r["outcome_reason"]
    assert r["outcome_reason"].startswith("walked: 20 WALK steps")
    assert "the commanded heading 90 deg" in r["outcome_reason"]
    assert r["forward_per_step_m"] == pytest.approx(0.01, rel=0.02)
    assert r["travel_heading_deg"] == pytest.approx(90.0, abs=0.5)
    md = markdown(r)
    assert md.splitlines()[2].startswith("**outcome: walked** — walked:")
    assert r["friction_peak"] == pytest.approx(0.35)  # the largest the planner reported
    assert "|f_t|/f_n at most 0.35" in md


def test_backwards_and_sideways_are_not_walks(tmp_path) -> None:
    back = outcome(tmp_path, heading_deg=-90.0)
    assert back["outcome"] == "no_walk" and back["net_forward_m"] < 0
    assert "-0.1" in back["outcome_reason"] and "toward -90 deg" in back["outcome_reason"]
    side = outcome(tmp_path, heading_deg=10.0)
    assert side["outcome"] == "no_walk" and side["net_forward_m"] > 0
    assert "sideways" in side["outcome_reason"] and "-80 deg off" in side["outcome_reason"]
    free = outcome(tmp_path, heading_deg=10.0, command_deg=None)  # no command: any direction
    assert free["outcome"] == "walked" and "direction of travel" in free["outcome_reason"]


def test_an_abort_names_its_reason(tmp_path) -> None:
    r = outcome(tmp_path, phases=("IDLE", "TIP_FORWARD", "SWING_UP", "WALK", "ABORT"),
                reasons=("robot quad0 landed",), vehicles={"quad0": (False, False),
                                                           "quad1": (False, False)})
    assert r["outcome"] == "aborted"
    assert r["outcome_reason"].startswith(
        "aborted: robot quad0 landed (in WALK, after 20 WALK steps)"), r["outcome_reason"]
    assert "quad0 and quad1 landed" in r["outcome_reason"]
    assert r["abort_reasons"] == ["robot quad0 landed"]


def test_a_stall_or_a_short_amplitude_is_degraded(tmp_path) -> None:
    why = "swing-up stalled at E = 0.1 J of 0.3 J (18.5 deg of 34): amplitude setpoint lowered"
    r = outcome(tmp_path, amplitude=18.5, setpoint=34.0, vehicles={"quad0": (False, False)},
                stall={"t": 4.0, "energy": 0.1, "energy_desired": 0.3, "amplitude_deg": 18.5,
                       "reason": why})
    assert r["outcome"] == "degraded"
    assert "15.5 deg below the gait's 34 deg" in r["outcome_reason"]
    assert "swing-up stalled at 18.5 deg" in r["outcome_reason"]
    assert r["abort_reasons"] == []  # the stall is no abort
    short = outcome(tmp_path, amplitude=31.0, setpoint=34.0)
    assert short["outcome"] == "degraded" and "3.0 deg below" in short["outcome_reason"]
    near = outcome(tmp_path, amplitude=32.5, setpoint=34.0)  # within 2 deg: walked
    assert near["outcome"] == "walked"


def test_a_silent_planner_and_landed_vehicles_did_not_walk(tmp_path) -> None:
    """The fresh-machine failure: no setpoint for 3 s after TIP_FORWARD, both vehicles landed
    on their watchdogs, the swing-up ran on without them and no WALK step followed."""
    r = outcome(tmp_path, steps=0, phases=("IDLE", "TIP_FORWARD", "SWING_UP", "STOP", "RAISE",
                                           "IDLE"), gap=("TIP_FORWARD", 3.0),
                vehicles={"quad0": (False, False), "quad1": (False, False)})
    assert r["outcome"] == "no_walk"
    why = r["outcome_reason"]
    assert why.startswith("no walk: the swing-up never reached WALK"), why
    assert "the planner sent no setpoint for 3.0 s after TIP_FORWARD" in why
    assert why.endswith("quad0 and quad1 landed")


def test_a_vehicle_left_in_the_air_or_a_restarted_planner_is_no_walk_that_ended(tmp_path):
    r = outcome(tmp_path, vehicles={"quad0": (False, False), "quad1": (True, True)})
    assert r["outcome"] == "aborted" and "quad1 still in the air" in r["outcome_reason"]
    r = outcome(tmp_path, phases=("IDLE", "TIP_FORWARD", "SWING_UP", "WALK", "IDLE"),
                planner_pids=(1, 2))
    assert r["outcome"] == "aborted"
    assert r["outcome_reason"].startswith("aborted: the planner restarted in WALK after 20")
    r = outcome(tmp_path, phases=("IDLE", "TIP_FORWARD", "SWING_UP", "WALK"))  # it never ended
    assert r["outcome"] == "aborted" and "never finished" in r["outcome_reason"]
    assert "no setpoint for the last" not in r["outcome_reason"]  # setpoints went on to the end


def test_an_arm_is_judged_as_the_walk_left_it_not_by_the_shutdown(tmp_path) -> None:
    stopped = outcome(tmp_path, arm_tail=(False, "protective-stop", True))
    assert stopped["outcome"] == "aborted"
    assert "arm0 not ok (protective-stop)" in stopped["outcome_reason"]
    # after its last setpoint the arm's program was ended on purpose (the run's shutdown)
    finished = outcome(tmp_path, arm_tail=(False, "finished", False))
    assert finished["outcome"] == "walked", finished["outcome_reason"]


def test_a_robot_that_held_through_the_gait_is_named_with_the_silence_before(tmp_path):
    """The planner went silent before the start (a service compiling its kernels), the robot's
    watchdog finished it, and it ignored the gait: the swing-up rocked nothing."""
    r = outcome(tmp_path, steps=0, phases=("IDLE", "TIP_FORWARD", "SWING_UP", "STOP", "RAISE",
                                           "IDLE"), gap=("IDLE", 1.8), held=True)
    assert r["outcome"] == "no_walk"
    assert ("arm0 held still through the gait (its watchdog, not following the setpoints): "
            "the planner sent no setpoint for 1.8 s before the start") in r["outcome_reason"]
    assert r["robots"]["arm0"]["holding_in_gait"] == pytest.approx(1.0)


def test_a_world_that_slid_makes_the_run_invalid(tmp_path) -> None:
    """A figure that rests on a broken invariant does not count: the world's contact point went
    23 % farther than its rim rolled, so the walk's own figures are not the object's."""
    ok = outcome(tmp_path)
    assert ok["outcome"] == "walked" and ok["slip_ratio"] == pytest.approx(1.0)
    assert ok["world"]["invariants_ok"]
    r = outcome(tmp_path, slide=0.23)
    assert r["outcome"] == "invalid" and r["slip_ratio"] == pytest.approx(1.23)
    assert r["outcome_reason"].startswith("invalid: the world broke its invariants (slip "
                                          "ratio 1.230")
    assert "BROKEN" in markdown(r)


def test_a_world_whose_c_left_its_cables_makes_the_run_invalid(tmp_path) -> None:
    """The DAE takes C's horizontal motion only: a world whose object's C went 12 cm beyond
    a 1 m cable rolled without slipping, and still no figure of it counts."""
    r = outcome(tmp_path, stretch=0.12)
    assert r["slip_ratio"] == pytest.approx(1.0)
    assert r["outcome"] == "invalid" and r["world"]["cable_stretch_max_m"] == pytest.approx(0.12)
    assert "C up to 120 mm beyond its cables" in r["outcome_reason"]
    assert "120.0 mm beyond a held cable: BROKEN" in markdown(r)


def test_a_fall_is_fell(tmp_path) -> None:
    r = outcome(tmp_path, fell=True)
    assert r["fell"] and r["outcome"] == "fell"


def test_what_sitl_knows_decides_too(tmp_path) -> None:
    r = outcome(tmp_path, steps=0, phases=("IDLE",))
    assert r["outcome"] == "no_walk" and r["outcome_reason"] == "no walk: the gait never started"
    o, why = judge(r, ["arm0", "arm1"], "robot(s) not ok within 10 s: {'arm1': 'not_ready'}")
    assert o == "no_walk"
    assert why.startswith("no walk: robot(s) not ok within 10 s")
    assert "arm1 never reported a state" in why and "\n" not in why


def test_a_torn_log_says_so_in_the_reason_and_in_the_table(tmp_path) -> None:
    p = tmp_path / "run.mcap"
    write_run(p)
    with open(p, "r+b") as f:
        f.truncate(p.stat().st_size - 300)
    r = analyse(p)
    assert not r["log_complete"] and "the log is torn (run.mcap)" in r["outcome_reason"]
    assert "**torn log**" in markdown(r)
    cli = subprocess.run([sys.executable, "-m", "cli.main", "report", str(p)],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0, cli.stderr
    lines = [ln for ln in cli.stdout.splitlines() if "│" in ln]
    assert "outcome" in lines[0] and "TORN" in cli.stdout
    js = subprocess.run([sys.executable, "-m", "cli.main", "report", str(p), "--json"],
                        capture_output=True, text=True, timeout=120)
    d = json.loads(js.stdout)
    assert d["outcome"] == r["outcome"] and d["log_complete"] is False


def test_the_report_of_a_run_whose_robot_never_spoke_is_written(tmp_path) -> None:
    # a robot the deployment names but the log never heard (its service died in prepare:
    # a base placed out of reach) still gets its line, and the report is written
    r = outcome(tmp_path)
    r["robots"]["arm9"] = {"type": "ur", "model": "ur10", "host": "127.0.0.9"}
    md = markdown(r)
    assert "| arm9 | 0 | - | - | - | - | never reported a state |" in md


def test_a_walk_along_a_circle_is_measured_against_it(tmp_path) -> None:
    """The gait steered along a 0.6 m circle and the world's C' went round it 3 cm out, 2 deg
    per step: the report's circle says so, from the truth at the WALK ends of step."""
    r = outcome(tmp_path, steps=40, command_deg=None, circle=(0.6, 2.0, 0.03))
    ci = r["circle"]
    assert ci["radius_m"] == 0.6 and ci["centre"] == [0.0, 0.0] and ci["circle_points"] == 40
    assert ci["circle_radius_error_m_rms"] == pytest.approx(0.03, abs=1e-3)
    assert ci["circle_radius_error_m_max_settled"] == pytest.approx(0.03, abs=1e-3)
    assert ci["circle_turn_deg"] == pytest.approx(2.0 * 39, abs=1.0)
    assert "circle of 0.6 m about (0.00, 0.00): C' 3.0 cm rms off it" in markdown(r)
    assert outcome(tmp_path)["circle"] is None  # a heading held: no circle
