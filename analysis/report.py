"""The report of a run, from its MCAP log alone (complete or torn).

First the outcome (`judge`): walked, degraded, aborted, fell, no_walk or invalid, with a reason
that names the cause. Then the columns of the paper's table: steps, the net forward distance and
distance per step of the object's contact point G (dynamics.walk, as `rockwalk simulate`
computes them), the travel heading, the heading error and the turn of the path, the spinning
amplitude mean and std; plus the oscillation energy, the latency from measurement to setpoint at
the robot (the robot states carry the measurement time and the arrival time of the last setpoint
they executed; the sensor's own delay before its measurement was on the bus is given apart), the
health counters of every service, decode errors, whether the object fell, and the robots.
Motion comes from the sim's ground truth when the log has it (SITL), otherwise from the
estimated object state.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from analysis.truth import estimator_accuracy, world_invariants
from dynamics.walk import MIN_STEPS, circle_fit, stride
from services.mcaplog import is_complete, iter_messages, log_files

KEYS = ("outcome", "outcome_reason", "steps", "net_forward_m", "forward_per_step_m",
        "travel_heading_deg", "heading_error_deg", "path_turn_deg", "amplitude_deg_mean",
        "amplitude_deg_std", "latency_ms_p50", "latency_ms_p99", "sensor_delay_ms",
        "decode_errors", "fell", "log_complete", "robots")
OUTCOMES = ("walked", "degraded", "aborted", "fell", "no_walk", "invalid")
OK_OUTCOMES = ("walked", "degraded")  # `rockwalk sitl` exits 0 for these only
AMPLITUDE_SHORTFALL_DEG = 2.0  # degraded when the WALK amplitude is further below the setpoint
SIDEWAYS_DEG = 45.0            # not walked when the travel is further off the commanded heading
SETPOINT_GAP_S = 1.0           # a silence of the planner worth naming in a reason
MOVING = ("TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE")


class RunLog:
    """The decoded series of one log."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.files = log_files(self.path)  # with the files of a rotated / restarted logger
        self.complete = all(is_complete(f) for f in self.files)
        self.truth: list[dict] = []
        self.state: list[dict] = []
        self.events: list[dict] = []
        self.status: list[dict] = []
        self.health: dict[tuple[str, int], dict] = {}
        self.robot_states: dict[str, list[dict]] = defaultdict(list)
        self.setpoints: dict[str, int] = defaultdict(int)
        self.setpoint_rows: dict[str, list[dict]] = defaultdict(list)
        self.topics: dict[str, int] = defaultdict(int)
        self.schemas: dict[str, str] = {}
        self.undecodable = 0
        for m in (x for f in self.files for x in iter_messages(f)):
            self.topics[m.topic] += 1
            self.schemas[m.topic] = m.schema
            if not m.topic.startswith("rw/"):
                continue
            try:
                d = json.loads(m.data)
            except ValueError:
                self.undecodable += 1
                continue
            if not isinstance(d, dict):
                self.undecodable += 1
                continue
            t = m.topic
            if t == "rw/1/sim/truth":
                self.truth.append(d)
            elif t == "rw/1/object/state":
                self.state.append(d)
            elif t == "rw/1/gait/event":
                self.events.append(d)
            elif t == "rw/1/gait/status":
                self.status.append(d)
            elif t.startswith("rw/1/health/"):
                if "service" in d and "pid" in d:
                    self.health[(d["service"], d["pid"])] = d
            elif t.startswith("rw/1/robot/") and t.endswith("/state"):
                self.robot_states[t.split("/")[3]].append(d)
            elif t.startswith("rw/1/robot/") and t.endswith("/setpoint"):
                self.setpoints[t.split("/")[3]] += 1
                self.setpoint_rows[t.split("/")[3]].append(d)

    def motion(self) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(source, t, q (n,5), G (n,3), D (n,3), energy_osc (n,)) of the object."""
        src, rows = ("truth", self.truth) if self.truth else ("estimate", self.state)
        rows = [r for r in rows if "q" in r and "G" in r]
        if not rows:
            z = np.zeros((0, 3))
            return src, np.zeros(0), np.zeros((0, 5)), z, z, np.zeros(0)
        t = np.array([r["t_meas"] for r in rows])
        q = np.array([r["q"] for r in rows])
        G = np.array([r["G"] for r in rows])
        D = np.array([r["D"] for r in rows])
        e = np.array([r.get("energy_osc", 0.0) for r in rows])
        return src, t, q, G, D, e


def _circle(log: RunLog, guidance: dict | None, ends: list[float]) -> dict | None:
    """How the walk followed the circle the gait was steering along (dynamics.walk.circle_fit
    of the foot of C at every WALK end of step, from the truth where there is one, else the
    estimate; its centre as the gait laid it out), with the circle; None without one."""
    if not (guidance and guidance.get("mode") == "circle" and ends):
        return None
    centre, radius = guidance.get("target"), guidance.get("radius")
    rows = [r for r in (log.truth or log.state) if "C" in r and "t_meas" in r]
    if not (rows and isinstance(radius, (int, float)) and radius > 0 and centre):
        return None
    t = np.array([r["t_meas"] for r in rows])
    c = np.array([r["C"][:2] for r in rows], float)
    k = np.clip(np.searchsorted(t, ends), 0, len(t) - 1)
    fit = circle_fit(c[k], centre, float(radius)).as_dict()
    return {"centre": [float(centre[0]), float(centre[1])], "radius_m": float(radius),
            "direction": int(guidance.get("direction", 1)), **fit}


def _walk_window(log: RunLog) -> tuple[float, float]:
    """[start, end] of walking: from the first status in a walking phase to the last."""
    walking = [s["t_meas"] for s in log.status if s.get("phase") in ("SWING_UP", "WALK", "STOP")]
    if not walking:
        return -math.inf, math.inf
    return min(walking), max(walking)


def _state_inputs(log: RunLog) -> dict[float, tuple[float, str]]:
    """Object states by measurement time (rounded to 1 us): (when their input was published,
    the input's key), for the states that say so (t_in_pub, logs from before it: none)."""
    return {round(float(r["t_meas"]), 6): (float(r["t_in_pub"]), str(r.get("input", "")))
            for r in log.state if r.get("t_in_pub")}


def _latency(log: RunLog) -> dict[str, Any]:
    """Measurement -> setpoint arrival at the robot, one value per executed setpoint (s).

    `chain`: from when the measurement was put on the bus (the input's t_pub, carried by the
    object state that holds its time) to the setpoint's arrival; `sensor`: the sensor's own
    delay before that (a sensor model's latency in SITL, the mocap system's in the field);
    `total`: both. A log whose states do not carry their input's publish time has the total
    only, as the chain (sensor None)."""
    inputs = _state_inputs(log)
    total, chain, sensor, names = [], [], [], set()
    for states in log.robot_states.values():
        seen = set()
        for s in states:
            seq = s.get("sp_seq", -1)
            if seq < 0 or seq in seen:
                continue
            seen.add(seq)
            t_meas, t_recv = float(s["sp_t_meas"]), float(s["sp_t_recv"])
            lat = t_recv - t_meas
            if not 0.0 <= lat < 10.0:
                continue
            total.append(lat)
            src = inputs.get(round(t_meas, 6))
            if src is not None and t_meas <= src[0] <= t_recv:
                chain.append(t_recv - src[0])
                sensor.append(src[0] - t_meas)
                names.add(src[1])
    if not inputs:
        chain = total
    return {"chain": np.array(chain), "sensor": np.array(sensor), "total": np.array(total),
            "inputs": sorted(n for n in names if n)}


def _ms(v: np.ndarray, q: float) -> float | None:
    return float(np.percentile(v, q) * 1e3) if len(v) else None


def _latency_hops(log: RunLog) -> dict[str, dict[str, float]]:
    """Where the latency goes, per executed setpoint (ms, p50/p99): `sensor` measurement -> its
    publication on the bus (the sensor's own delay; in a log without the input's publish time,
    the world's truth publish, `sim`), `estimator` -> its state's publish, `planner` -> the
    setpoint's publish, `robot` -> its arrival at the robot; each hop includes its transport.
    Only from logs whose messages carry `t_pub`."""
    truth_pub = {round(float(r["t_meas"]), 6): float(r["t_pub"]) for r in log.truth
                 if r.get("t_pub")}
    state_pub = {round(float(r["t_meas"]), 6): float(r["t_pub"]) for r in log.state
                 if r.get("t_pub")}
    inputs = _state_inputs(log)
    sp_pub = {(rid, int(r["seq"])): float(r["t_pub"]) for rid, rows in log.setpoint_rows.items()
              for r in rows if "seq" in r and "t_pub" in r}
    hops: dict[str, list[float]] = {"sensor": [], "sim": [], "estimator": [], "planner": [],
                                    "robot": []}
    for rid, states in log.robot_states.items():
        seen = set()
        for s in states:
            seq = int(s.get("sp_seq", -1))
            if seq < 0 or seq in seen or (rid, seq) not in sp_pub:
                continue
            seen.add(seq)
            k = round(float(s["sp_t_meas"]), 6)
            t_sp = sp_pub[(rid, seq)]
            t_state = state_pub.get(k)
            if t_state is None:
                continue
            t_in = inputs.get(k, (truth_pub.get(k), ""))[0] if inputs else truth_pub.get(k)
            if t_in is not None:
                hops["sensor" if inputs else "sim"].append(t_in - float(s["sp_t_meas"]))
                hops["estimator"].append(t_state - t_in)
            hops["planner"].append(t_sp - t_state)
            hops["robot"].append(float(s["sp_t_recv"]) - t_sp)
    return {k: {"p50": float(np.percentile(v, 50) * 1e3), "p99": float(np.percentile(v, 99) * 1e3)}
            for k, v in hops.items() if v}


def _amplitudes(t: np.ndarray, phi: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """|phi| at each extreme of the rocking between t0 and t1 (one per step)."""
    sel = (t >= t0) & (t <= t1)
    t, phi = t[sel], phi[sel]
    amps = []
    if len(phi) < 3:
        return np.zeros(0)
    sign = np.sign(phi)
    cross = np.flatnonzero(np.diff(sign) != 0)
    for a, b in zip(cross[:-1], cross[1:], strict=True):
        amps.append(float(np.max(np.abs(phi[a + 1:b + 1]))))
    return np.array(amps)


def _tracking_error(states: list[dict], setpoints: list[dict],
                    max_extrapolation_s: float = 0.1) -> tuple[float | None, int]:
    """RMS distance (m) of the measured attachment point from the setpoint it was executing
    (its `sp_seq`), the setpoint carried along its velocity to the state's time (at most
    `max_extrapolation_s`); holding states are left out. Returns (rms, samples)."""
    by_seq = {int(s["seq"]): s for s in setpoints if "seq" in s and "position" in s}
    err = []
    for st in states:
        sp = by_seq.get(int(st.get("sp_seq", -1)))
        if sp is None or st.get("holding") or "position" not in st:
            continue
        dt = min(max(float(st["t_meas"]) - float(sp.get("t_pub", st["t_meas"])), 0.0),
                 max_extrapolation_s)
        target = np.asarray(sp["position"], float) + dt * np.asarray(
            sp.get("velocity", [0.0, 0.0, 0.0]), float)
        err.append(float(np.linalg.norm(np.asarray(st["position"], float) - target)))
    if not err:
        return None, 0
    return float(np.sqrt(np.mean(np.square(err)))), len(err)


CARRYING = MOVING  # gait phases on taut cables


def _vehicle(states: list[dict], setpoints: list[dict]) -> dict[str, Any]:
    """A flying robot's figures (states with thrust_pct, px4): the mean thrust (% of the
    maximum) while the cables carry the object (executing a setpoint of a moving gait phase,
    in the air; not the flight phases nor ABORT), and
    how it ended (armed, in the air). Empty for robots without thrust."""
    if not any(s.get("thrust_pct", -1.0) >= 0.0 for s in states):
        return {}
    phase = {int(sp["seq"]): sp.get("phase", "") for sp in setpoints if "seq" in sp}
    thr = [float(s["thrust_pct"]) for s in states if s.get("thrust_pct", -1.0) >= 0.0
           and s.get("in_air") and phase.get(int(s.get("sp_seq", -1)), "") in CARRYING]
    last = states[-1]
    return {"thrust_pct_mean": float(np.mean(thr)) if thr else None,
            "thrust_samples": len(thr),
            "flew": any(s.get("in_air") for s in states),
            "final_armed": bool(last.get("armed")), "final_in_air": bool(last.get("in_air"))}


def _health(log: RunLog) -> dict[str, dict[str, Any]]:
    """Per service: counters of every incarnation added up, and how often it restarted."""
    health: dict[str, dict[str, Any]] = {}
    for (svc, _pid), h in log.health.items():  # first-seen order: incarnations in turn
        prev = health.get(svc)
        cur = {k: h.get(k, 0) for k in ("msgs_in", "msgs_out", "decode_errors",
                                        "deadline_misses")}
        cur["counters"] = dict(h.get("counters", {}))
        cur["sched"] = h.get("sched", "")
        cur["restarts"] = 0
        if prev is not None:  # restarted: counters of every incarnation add up
            cur["restarts"] = prev["restarts"] + 1
            for k in ("msgs_in", "msgs_out", "decode_errors", "deadline_misses"):
                cur[k] += prev[k]
            for k, v in prev["counters"].items():
                cur["counters"][k] = cur["counters"].get(k, 0) + v
        health[svc] = cur
    return health


def _gait_window(log: RunLog) -> tuple[float, float] | None:
    """[first, last] status time of a moving gait phase, None if the gait never moved."""
    ts = [float(s["t_meas"]) for s in log.status if s.get("phase") in MOVING]
    return (min(ts), max(ts)) if ts else None


def _robots(log: RunLog) -> dict[str, dict[str, Any]]:
    """Per robot: states, setpoints, holding, rejections, travel, tracking, the fraction of
    its states that held while the gait moved (its service's watchdog: it was not following),
    how it ended: ok and mode of its last state while it was commanded (up to 0.5 s after its
    last setpoint: the shutdown after the run, when an arm's program is ended on purpose, is
    not how the walk left it); a vehicle's thrust, and armed and in the air at the end."""
    robots = {}
    window = _gait_window(log)
    for rid, states in sorted(log.robot_states.items()):
        pos = np.array([s["position"] for s in states])
        t_sp = max((float(r["t_pub"]) for r in log.setpoint_rows.get(rid, []) if "t_pub" in r),
                   default=math.inf)
        last = next((s for s in reversed(states) if float(s["t_meas"]) <= t_sp + 0.5),
                    states[-1])
        robots[rid] = {"states": len(states), "setpoints": log.setpoints.get(rid, 0),
                       "holding_samples": sum(1 for s in states if s.get("holding")),
                       "rejected": max((s.get("rejected", 0) for s in states), default=0),
                       "travel_m": float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
                       if len(pos) > 1 else 0.0,
                       "final_ok": bool(last.get("ok", True)),
                       "final_mode": str(last.get("mode", ""))}
        if window is not None:
            during = [bool(s.get("holding")) for s in states
                      if window[0] <= float(s["t_meas"]) <= window[1]]
            robots[rid]["holding_in_gait"] = float(np.mean(during)) if during else None
        rms, n = _tracking_error(states, log.setpoint_rows.get(rid, []))
        robots[rid]["tracking_error_m_rms"] = rms
        robots[rid]["tracking_samples"] = n
        robots[rid].update(_vehicle(states, log.setpoint_rows.get(rid, [])))
    return robots


def _setpoint_silence(log: RunLog) -> dict[str, Any] | None:
    """The planner's longest silence while the gait moved: the largest gap between setpoints
    (any robot) next to one of a moving gait phase (named: the one before the gap, or after it
    when the gap began as the gait started), or the log's end after the last such setpoint (a
    planner that died and stayed dead). None without setpoints."""
    rows = sorted((float(r["t_pub"]), str(r.get("phase", ""))) for rr in log.setpoint_rows.values()
                  for r in rr if "t_pub" in r)
    if not rows:
        return None
    best: dict[str, Any] = {"gap_s": 0.0, "phase": "", "t": rows[0][0], "trailing": False}
    for (ta, pa), (tb, pb) in zip(rows[:-1], rows[1:], strict=True):
        if (pa in MOVING or pb in MOVING) and tb - ta > best["gap_s"]:
            best = {"gap_s": tb - ta, "phase": pa if pa in MOVING else pb, "t": ta,
                    "trailing": False}
    t_end = max([float(s["t_meas"]) for ss in log.robot_states.values() for s in ss[-1:]]
                + [float(s["t_meas"]) for s in log.status[-1:]], default=rows[-1][0])
    t_last, p_last = rows[-1]
    if p_last in MOVING and t_end - t_last > best["gap_s"]:
        best = {"gap_s": t_end - t_last, "phase": p_last, "t": t_last, "trailing": True}
    window = _gait_window(log)
    before = [t for t, _ in rows if window is not None and t <= window[0]]
    best["before_start_s"] = float(np.max(np.diff(before))) if len(before) > 1 else 0.0
    return best


def analyse(path: str | Path) -> dict[str, Any]:
    """The report dict (KEYS first, then details)."""
    log = RunLog(path)
    src, t, q, G, D, e_osc = log.motion()
    t0, t1 = _walk_window(log)
    records = [ev["data"] for ev in log.events
               if ev.get("kind") == "step" and isinstance(ev.get("data"), dict)]
    walk_steps = [r for r in records if r.get("phase") == "WALK"]
    steps = len(walk_steps)
    guidance = None
    stall = None
    friction_peak: float | None = None  # every incarnation's largest |f_t|/f_n judged at G
    reasons: list[str] = []
    for st in log.status:
        d = st.get("data", {})
        fp = d.get("friction_peak")
        if isinstance(fp, (int, float)) and math.isfinite(fp):
            friction_peak = max(friction_peak or 0.0, float(fp))
        if d.get("guidance"):
            guidance = d["guidance"]
        if d.get("stall") and stall is None:
            stall = d["stall"]
        for r in d.get("reasons", []) or []:  # every incarnation's, in order, once
            if r not in reasons:
                reasons.append(r)
    abort_phase = None
    for ev in log.events:  # the gait's abort events (a status may not have followed them)
        r = (ev.get("data") or {}).get("reason")
        if ev.get("kind") == "abort" and r:
            abort_phase = abort_phase or (ev.get("data") or {}).get("phase")
            if r not in reasons:
                reasons.append(r)
    abort_reasons = [r for r in reasons if not (stall and r == stall.get("reason"))]
    cmd = None
    if guidance and guidance.get("mode") == "heading" and isinstance(
            guidance.get("heading"), (int, float)) and math.isfinite(guidance["heading"]):
        cmd = math.degrees(float(guidance["heading"]))
    ends = [float(r["t"]) for r in walk_steps if isinstance(r.get("t"), (int, float))]
    walk_stride = stride(t, G, ends, cmd) if len(t) else stride([], np.zeros((0, 2)), ends, cmd)
    path_len = (float(np.sum(np.linalg.norm(np.diff(G[:, :2], axis=0), axis=1)))
                if len(t) > 1 else 0.0)
    net_d = 0.0
    if len(t):  # the object's own displacement, start to end, along the first heading
        h0 = float(q[0, 2]) + math.pi / 2
        net_d = float((D[-1, :2] - D[0, :2]) @ np.array([math.cos(h0), math.sin(h0)]))
    ext = np.array([abs(r["extreme"]) for r in walk_steps if r.get("extreme") is not None])
    if len(ext) == 0 and len(t):
        ext = _amplitudes(t, q[:, 4], t0, t1)
    swing = [abs(r["extreme"]) for r in records if r.get("phase") == "SWING_UP"
             and r.get("extreme") is not None]
    lat = _latency(log)
    fell = any(r.get("fell") for r in log.truth) or bool(
        len(q) and np.max(np.abs(q[:, 3])) > math.radians(80.0))
    health = _health(log)
    decode_errors = sum(h["decode_errors"] for h in health.values())
    walk = (t >= t0) & (t <= t1) if len(t) else np.zeros(0, bool)
    phases = []
    for s in log.status:
        if not phases or phases[-1] != s.get("phase"):
            phases.append(s.get("phase"))
    last_status = log.status[-1]["data"] if log.status else {}
    sd = _ms(lat["sensor"], 50)
    report = {
        "outcome": "",
        "outcome_reason": "",
        **{k: v for k, v in walk_stride.as_dict().items() if k != "steps"},
        "steps": steps,
        "amplitude_deg_mean": float(np.degrees(ext.mean())) if len(ext) else 0.0,
        "amplitude_deg_std": float(np.degrees(ext.std())) if len(ext) else 0.0,
        "latency_ms_p50": _ms(lat["chain"], 50),
        "latency_ms_p99": _ms(lat["chain"], 99),
        "sensor_delay_ms": sd,
        "decode_errors": int(decode_errors),
        "fell": bool(fell),
        "log_complete": log.complete,
        "robots": _robots(log),
        "motion_source": src,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "walk_steps": int(last_status.get("walk_steps", 0) or 0) if last_status else 0,
        "g_path_m": path_len,
        "object_displacement_m": net_d,
        "all_steps": len(records),
        "swing_up_amplitude_deg_max": float(np.degrees(max(swing))) if swing else None,
        "amplitude_setpoint_deg": last_status.get("amplitude_setpoint_deg"),
        "stall": stall,
        "friction_peak": friction_peak,
        "energy_osc_mean_j": float(e_osc[walk].mean()) if walk.any() else 0.0,
        "energy_desired_j": last_status.get("energy_desired") if last_status else None,
        "phases": phases,
        "abort_reasons": abort_reasons,
        "abort_phase": abort_phase,
        "setpoint_silence": _setpoint_silence(log),
        "latency_samples": int(len(lat["chain"])),
        "latency_inputs": lat["inputs"],
        "sensor_delay_ms_p99": _ms(lat["sensor"], 99),
        "latency_total_ms_p50": _ms(lat["total"], 50),
        "latency_total_ms_p99": _ms(lat["total"], 99),
        "latency_hops_ms": _latency_hops(log),
        "health": health,
        "log_files": [f.name for f in log.files],
        "torn_files": [f.name for f in log.files if not is_complete(f)],
        "topics": dict(log.topics),
    }
    report["circle"] = _circle(log, guidance, ends)
    inv = world_invariants(log.truth)
    report["slip_ratio"] = inv["slip_ratio"] if inv else None
    report["constraint_residual_max"] = inv["constraint_residual_max"] if inv else None
    report["world"] = inv
    acc = estimator_accuracy(log.truth, log.state)
    inputs = sorted(k for k in log.topics if k.startswith("rw/1/sensor/"))
    report["estimator"] = {"backend": _estimator_backend(log.state), "inputs": inputs,
                           **({} if acc is None else acc)}
    report["outcome"], report["outcome_reason"] = judge(report)
    return report


def _estimator_backend(states: list[dict]) -> str | None:
    """Which estimator made the object states (their `source`: filter, truth)."""
    srcs = sorted({str(s.get("source")) for s in states if s.get("source")})
    return "+".join(srcs) if srcs else None


def _names(ids: list[str]) -> str:
    return ids[0] if len(ids) == 1 else ", ".join(ids[:-1]) + " and " + ids[-1]


def _endings(robots: dict[str, dict[str, Any]]) -> tuple[list[str], list[str]]:
    """How the robots ended, in words: (every ending, the ones a walk must not end with). A
    vehicle (its states have thrust) must end landed and disarmed; any other robot ok (not in
    a protective stop, with its controller)."""
    groups: dict[str, list[str]] = defaultdict(list)
    bad: dict[str, list[str]] = defaultdict(list)
    for rid, rb in robots.items():
        if "final_armed" in rb:
            if rb.get("final_in_air"):
                bad["still in the air"].append(rid)
            elif rb.get("final_armed"):
                bad["landed but still armed"].append(rid)
            elif rb.get("flew"):
                groups["landed"].append(rid)
            else:
                bad["never flew"].append(rid)
        elif not rb.get("final_ok", True):
            mode = rb.get("final_mode") or "?"
            bad[f"not ok ({mode})"].append(rid)
    every = [f"{_names(v)} {k}" for k, v in {**groups, **bad}.items()]
    return every, [f"{_names(v)} {k}" for k, v in bad.items()]


def _cut(phases: list[str]) -> str | None:
    """The moving phase in which the gait stopped without finishing (a restarted planner
    starts over in IDLE; a dead one leaves the log in that phase), or None."""
    for a, b in zip(phases[:-1], phases[1:], strict=True):
        if a in ("TIP_FORWARD", "SWING_UP", "WALK", "STOP") and b == "IDLE":
            return a
    if phases and phases[-1] in MOVING:
        return phases[-1]
    return None


def judge(r: dict[str, Any], expected_robots: list[str] | tuple[str, ...] = (),
          failure: str | None = None) -> tuple[str, str]:
    """The outcome of a run and its one-line reason, from its report (and, for `rockwalk sitl`,
    the robots its deployment has and why the run itself failed before the walk, if it did).

    invalid: the SITL world broke its invariants (it slid, its input jumped, or its C left the
    cables): nothing it measured counts; walked: WALK steps with net progress along the
    commanded heading (or the direction of travel), within SIDEWAYS_DEG of it, no abort, not
    fallen, every robot ended as it must;
    degraded: the same, but the WALK amplitude more than AMPLITUDE_SHORTFALL_DEG below the
    gait's setpoint or the swing-up stalled (the gait lowered its setpoint); aborted: the gait
    aborted, the planner died mid-gait, or a robot did not end as it must; fell; no_walk: no
    WALK steps, too few to measure, or no progress (backwards, sideways)."""
    steps = int(r.get("steps", 0))
    phases = [str(p) for p in r.get("phases", []) if p]
    robots = r.get("robots", {})
    every, bad = _endings(robots)
    missing = [i for i in expected_robots if not robots.get(i, {}).get("states")]
    unheard = f"{_names(missing)} never reported a state" if missing else ""
    if unheard:
        bad.append(unheard)
    sil = r.get("setpoint_silence") or {}
    held = [i for i, rb in robots.items() if (rb.get("holding_in_gait") or 0.0) > 0.5]
    stood = ""
    if held:
        pre = float(sil.get("before_start_s", 0.0))
        stood = (f"{_names(held)} held still through the gait (its watchdog, not following the "
                 "setpoints)" + (f": the planner sent no setpoint for {pre:.1f} s before the "
                                 "start" if pre >= SETPOINT_GAP_S else ""))
        bad.append(stood)
    silence = ""
    if sil.get("gap_s", 0.0) >= SETPOINT_GAP_S:
        silence = (f"the planner sent no setpoint for the last {sil['gap_s']:.1f} s of the log "
                   f"after {sil['phase']}" if sil.get("trailing") else
                   f"the planner sent no setpoint for {sil['gap_s']:.1f} s after {sil['phase']}")
    notes = []
    if not r.get("log_complete", True):
        torn = r.get("torn_files") or r.get("log_files") or []
        notes.append(f"the log is torn ({', '.join(torn)}): figures up to its last chunk")

    def line(head: str, *parts: str) -> str:
        return " ".join("; ".join([head, *[p for p in parts if p], *notes]).split())

    ends = "; ".join(every)
    health = r.get("health", {})
    world = r.get("world")
    if world and not world.get("invariants_ok", True):
        return "invalid", line(
            f"invalid: the world broke its invariants (slip ratio {world['slip_ratio']:.3f}, "
            f"constraint residual {1e3 * world['constraint_residual_max']:.2f} mm, C up to "
            f"{1e3 * world.get('cable_stretch_max_m', 0.0):.0f} mm beyond its cables): no figure "
            f"of this run counts; {steps} WALK steps")
    if r.get("fell"):
        return "fell", line(f"fell: the object fell after {steps} WALK steps", silence, stood,
                            ends)
    if r.get("abort_reasons") or "ABORT" in phases:
        why = (r.get("abort_reasons") or ["the gait aborted"])[0]
        at = f"in {r['abort_phase']}, " if r.get("abort_phase") else ""
        return "aborted", line(f"aborted: {why} ({at}after {steps} WALK steps)", silence,
                               stood, ends)
    if failure and steps == 0:
        return "no_walk", line(f"no walk: {failure}", silence, unheard, stood, ends)
    cut = _cut(phases)
    if cut is not None and steps > 0:
        died = health.get("planner", {}).get("restarts", 0) > 0
        head = (f"aborted: the planner restarted in {cut} after {steps} WALK steps (its new "
                "gait started over in IDLE)" if died else
                f"aborted: the gait never finished: it stopped in {cut} after {steps} WALK steps")
        return "aborted", line(head, silence, stood, ends)
    if steps == 0:
        if not phases:
            head = "no walk: the planner published no gait status"
        elif phases == ["IDLE"]:
            head = "no walk: the gait never started"
        elif "SWING_UP" in phases:
            amp = r.get("swing_up_amplitude_deg_max")
            sp = r.get("amplitude_setpoint_deg")
            head = ("no walk: the swing-up never reached WALK" + (
                f" (at most {amp:.1f} deg" + (f" of {sp:g}" if sp else "") + ")"
                if amp is not None else ""))
        else:
            head = f"no walk: the gait got to {phases[-1]} only"
        return "no_walk", line(head, failure or "", silence, unheard, stood, ends)
    if steps < MIN_STEPS:
        return "no_walk", line(f"no walk: only {steps} WALK steps ({MIN_STEPS} are needed to "
                               "measure progress)", silence, ends)
    net = float(r.get("net_forward_m", 0.0))
    cmd = r.get("commanded_heading_deg")
    travel = r.get("travel_heading_deg")
    ref = f"the commanded heading {cmd:.0f} deg" if cmd is not None else "its direction of travel"
    if net <= 0.0:
        tr = f" (it travelled toward {travel:.0f} deg)" if travel is not None else ""
        return "no_walk", line(f"no walk: {steps} WALK steps but {net:+.3f} m along {ref}{tr}",
                               ends)
    err = r.get("heading_error_deg")
    if err is not None and abs(err) > SIDEWAYS_DEG:
        return "no_walk", line(f"no walk: the object went sideways, toward {travel:.0f} deg, "
                               f"{err:+.0f} deg off {ref} ({net:.3f} m along it)", ends)
    if bad:
        return "aborted", line(f"aborted: walked {steps} steps, but " + "; ".join(bad))
    walked = (f"{steps} WALK steps, {net:.3f} m ({100 * float(r.get('forward_per_step_m', 0)):.2f}"
              f" cm/step) along {ref}")
    short = []
    amp, sp = float(r.get("amplitude_deg_mean", 0.0)), r.get("amplitude_setpoint_deg")
    if sp is not None and amp < float(sp) - AMPLITUDE_SHORTFALL_DEG:
        short.append(f"amplitude {amp:.1f} deg, {float(sp) - amp:.1f} deg below the gait's "
                     f"{float(sp):g} deg")
    stall = r.get("stall")
    if stall:
        short.append(f"the swing-up stalled at {float(stall.get('amplitude_deg', 0.0)):.1f} deg "
                     "(the gait lowered its setpoint)")
    if short:
        return "degraded", line("degraded: " + "; ".join(short), walked)
    return "walked", line(f"walked: {walked}", ends)


def markdown(report: dict[str, Any], plots: list[str] | None = None) -> str:
    """report.md: the outcome, the table, the counters and the plots."""
    r = report

    def num(v: Any, fmt: str) -> str:
        return "n/a" if v is None else format(v, fmt)

    lines = ["# rockwalk run report", "",
             f"**outcome: {r['outcome']}** — {r['outcome_reason']}", ""]
    if not r["log_complete"]:
        lines += [f"**torn log**: {', '.join(r.get('torn_files') or r['log_files'])} lacks its "
                  "summary (a killed logger): the figures reach its last complete chunk "
                  "(`rockwalk report --recover` rewrites it)", ""]
    lines += ["| steps | net forward (m) | per step (m) | travel heading (deg) | heading error "
              "(deg) | path turn (deg) | amplitude (deg) | fell |",
              "|---|---|---|---|---|---|---|---|",
              f"| {r['steps']} | {r['net_forward_m']:.3f} | {r['forward_per_step_m']:.4f} | "
              f"{num(r['travel_heading_deg'], '.1f')} | {num(r['heading_error_deg'], '+.1f')} | "
              f"{num(r['path_turn_deg'], '+.1f')} | "
              f"{r['amplitude_deg_mean']:.1f} ± {r['amplitude_deg_std']:.1f} | {r['fell']} |", ""]
    lat = ("n/a" if r["latency_ms_p50"] is None else
           f"p50 {r['latency_ms_p50']:.2f} ms, p99 {r['latency_ms_p99']:.2f} ms "
           f"({r['latency_samples']} setpoints)")
    if r.get("sensor_delay_ms") is not None:
        lat += (f"; before it, the sensor's own delay p50 {r['sensor_delay_ms']:.2f} ms "
                f"({', '.join(r.get('latency_inputs') or [])})")
    hops = r.get("latency_hops_ms") or {}
    if hops:
        lat += " — per hop p50/p99: " + ", ".join(
            f"{k} {v['p50']:.2f}/{v['p99']:.2f}" for k, v in hops.items())
    cmd = r.get("commanded_heading_deg")
    lines += [f"- latency from the measurement on the bus to the setpoint at the robot: {lat}",
              f"- commanded heading: {num(cmd, '.1f')} deg"
              + ("" if cmd is not None else " (none: the stride is along the direction of "
                 "travel)"),
              f"- oscillation energy while walking: {r['energy_osc_mean_j']:.4f} J "
              f"(desired {r['energy_desired_j']})",
              f"- phases: {' -> '.join(str(p) for p in r['phases'])}",
              f"- abort reasons: {r['abort_reasons'] or 'none'}",
              "- friction at G, as the planner judged it: "
              + (f"|f_t|/f_n at most {r['friction_peak']:.2f}"
                 if r.get("friction_peak") is not None else "not judged"),
              f"- decode errors: {r['decode_errors']}; log complete: {r['log_complete']}; "
              f"motion from {r['motion_source']}"]
    ci = r.get("circle")
    if ci:
        lines.append(f"- circle of {ci['radius_m']:g} m about ({ci['centre'][0]:.2f}, "
                     f"{ci['centre'][1]:.2f}): C' {100 * ci['circle_radius_error_m_rms']:.1f} cm "
                     f"rms off it, {100 * ci['circle_radius_error_m_max']:.1f} cm at most "
                     f"({100 * ci['circle_radius_error_m_max_settled']:.1f} cm after 20 steps), "
                     f"turned {ci['circle_turn_deg']:.0f} deg over {ci['circle_points']} ends "
                     "of step")
    w = r.get("world")
    if w:
        lines.append(f"- the world's invariants: slip ratio {w['slip_ratio']:.4f} (the contact "
                     f"point's path {w['contact_path_m']:.2f} m over the arc its rim rolled "
                     f"{w['rim_arc_m']:.2f} m), largest constraint residual "
                     f"{1e3 * w['constraint_residual_max']:.3f} mm, slide "
                     f"{1e3 * w['slide_m']:.3f} mm, C at most "
                     f"{1e3 * w.get('cable_stretch_max_m', 0.0):.1f} mm beyond a held cable: "
                     + ("they hold" if w["invariants_ok"] else "BROKEN"))
    est = r.get("estimator") or {}
    if est.get("samples"):
        lines.append(f"- estimator ({est.get('backend')}, on {', '.join(est['inputs'])}) "
                     f"against the truth: spin {est['rms_phi_deg']:.2f} deg, nutation "
                     f"{est['rms_theta_deg']:.2f} deg, precession {est['rms_psi_deg']:.2f} deg, "
                     f"G {1e3 * est['rms_G_m']:.1f} mm rms")
    subs = r.get("substitutions") or []
    if subs:
        lines.append(f"- SITL of {r.get('deployment')}: " + "; ".join(
            f"{s['key']} -> {s['now'] if not isinstance(s['now'], dict) else '(added)'}"
            for s in subs))
    lines += ["",
              "| service | in | out | decode errors | deadline misses | restarts | counters |",
              "|---|---|---|---|---|---|---|"]
    for name, h in r["health"].items():
        lines.append(f"| {name} | {h['msgs_in']} | {h['msgs_out']} | {h['decode_errors']} | "
                     f"{h['deadline_misses']} | {h['restarts']} | {json.dumps(h['counters'])} |")
    lines += ["", "| robot | states | setpoints | holding samples | rejected | travel (m) | "
              "ended |", "|---|---|---|---|---|---|---|"]
    for rid, rb in r["robots"].items():
        if "final_armed" in rb:
            end = ("in the air" if rb.get("final_in_air") else "landed") + (
                ", armed" if rb.get("final_armed") else ", disarmed")
        else:
            end = ("ok" if rb.get("final_ok", True) else "not ok") + (
                f" ({rb['final_mode']})" if rb.get("final_mode") else "")
        if "states" not in rb:  # named by the deployment, never heard on the bus
            lines.append(f"| {rid} | 0 | - | - | - | - | never reported a state |")
            continue
        lines.append(f"| {rid} | {rb['states']} | {rb['setpoints']} | {rb['holding_samples']} |"
                     f" {rb['rejected']} | {rb['travel_m']:.3f} | {end} |")
    for p in plots or []:
        lines += ["", f"![{Path(p).stem}]({Path(p).name})"]
    return "\n".join(lines) + "\n"


def plots(path: str | Path, out_dir: str | Path) -> list[str]:
    """Fig. 9(a)-like: path of G, D and C seen from above; Fig. 9(b)-like: spin, nutation and
    oscillation energy over time. Titles, units, a legend for every line, outside the axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = RunLog(path)
    src, t, q, G, D, e = log.motion()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    if not len(t):
        return files
    what = "true state (the sim's)" if src == "truth" else "estimated state"
    outside = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0,
               "fontsize": "small"}
    C = np.array([r["C"] for r in (log.truth or log.state)])
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(G[:, 0], G[:, 1], "r-", lw=0.8, label="G, contact point on the ground")
    ax.plot(D[:, 0], D[:, 1], "k-", lw=0.8, label="D, centre of the base disk")
    ax.plot(C[:, 0], C[:, 1], "b-", lw=0.8, label="C, control point (held by the robots)")
    ax.plot(C[0, 0], C[0, 1], "bo", ms=4, label="start of C")
    ax.plot(C[-1, 0], C[-1, 1], "bs", ms=4, label="end of C")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"paths seen from above, {what} (Fig. 9a)")
    ax.legend(**outside)
    f = out_dir / "fig9a_path.png"
    fig.savefig(f, dpi=120, bbox_inches="tight")
    plt.close(fig)
    files.append(str(f))
    tt = t - t[0]
    fig, axs = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    axs[0].plot(tt, np.degrees(q[:, 4]), lw=0.8, label="phi, spin")
    axs[0].set_ylabel("spin (deg)")
    axs[1].plot(tt, np.degrees(q[:, 3]), lw=0.8, label="theta, nutation")
    axs[1].set_ylabel("nutation (deg)")
    axs[2].plot(tt, e, lw=0.8, label="E_osc, oscillation energy")
    axs[2].set_ylabel("energy (J)")
    axs[2].set_xlabel(f"t (s) from the first {what}")
    steps = [ev["t_meas"] - t[0] for ev in log.events if ev.get("kind") == "step"]
    for k, ts in enumerate(steps):
        axs[0].axvline(ts, color="0.8", lw=0.5, zorder=0,
                       label="a step: the gait's step event" if k == 0 else None)
    for ax in axs:
        ax.legend(**outside)
    fig.suptitle(f"spin, nutation and oscillation energy over time, {what} (Fig. 9b)", y=0.94)
    f = out_dir / "fig9b_spin_nutation.png"
    fig.savefig(f, dpi=120, bbox_inches="tight")
    plt.close(fig)
    files.append(str(f))
    return files
