"""The report of a run, from its MCAP log alone (complete or torn).

Columns of the paper's table: steps, net forward distance, distance per step, spinning
amplitude mean and std; plus the oscillation energy, the latency from measurement to setpoint
at the robot (the robot states carry the measurement time and the arrival time of the last
setpoint they executed), the health counters of every service, decode errors, whether the
object fell, and the robots. Motion comes from the sim's ground truth when the log has it
(SITL), otherwise from the estimated object state.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from services.mcaplog import is_complete, iter_messages, log_files

KEYS = ("steps", "net_forward_m", "forward_per_step_m", "amplitude_deg_mean",
        "amplitude_deg_std", "latency_ms_p50", "latency_ms_p99", "decode_errors", "fell",
        "robots")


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


def _walk_window(log: RunLog) -> tuple[float, float]:
    """[start, end] of walking: from the first status in a walking phase to the last."""
    walking = [s["t_meas"] for s in log.status if s.get("phase") in ("SWING_UP", "WALK", "STOP")]
    if not walking:
        return -math.inf, math.inf
    return min(walking), max(walking)


def _forward(walk: list[dict], guidance: dict | None) -> float:
    """Forward displacement of C along the desired heading, step by step (as the closed-loop
    simulation's summary computes it from the same step records)."""
    fwd = 0.0
    for a, b in zip(walk[:-1], walk[1:], strict=False):
        if guidance and guidance.get("mode") == "heading":
            hd = float(guidance["heading"])
        else:
            h, he = a.get("heading"), a.get("heading_error")
            hd = (h + he) if isinstance(h, (int, float)) and isinstance(he, (int, float)) \
                and math.isfinite(h + he) else math.pi / 2  # heading_of(psi = 0)
        d = np.asarray(b["c"][:2], float) - np.asarray(a["c"][:2], float)
        fwd += float(d @ np.array([math.cos(hd), math.sin(hd)]))
    return fwd


def _latency(log: RunLog) -> np.ndarray:
    """Measurement -> setpoint arrival at the robot (s), one value per executed setpoint."""
    out = []
    for states in log.robot_states.values():
        seen = set()
        for s in states:
            seq = s.get("sp_seq", -1)
            if seq < 0 or seq in seen:
                continue
            seen.add(seq)
            lat = s["sp_t_recv"] - s["sp_t_meas"]
            if 0.0 <= lat < 10.0:
                out.append(lat)
    return np.array(out)


def _latency_hops(log: RunLog) -> dict[str, dict[str, float]]:
    """Where the latency goes, per executed setpoint (ms, p50/p99): `sim` measurement -> the
    world's publish, `estimator` -> its state's publish, `planner` -> the setpoint's publish,
    `robot` -> its arrival at the robot; each hop includes its transport. Only from logs whose
    messages carry `t_pub`; a setpoint whose measurement has no truth sample skips `sim`."""
    truth_pub = {round(float(r["t_meas"]), 6): float(r["t_pub"]) for r in log.truth
                 if r.get("t_pub")}
    state_pub = {round(float(r["t_meas"]), 6): float(r["t_pub"]) for r in log.state
                 if r.get("t_pub")}
    sp_pub = {(rid, int(r["seq"])): float(r["t_pub"]) for rid, rows in log.setpoint_rows.items()
              for r in rows if "seq" in r and "t_pub" in r}
    hops: dict[str, list[float]] = {"sim": [], "estimator": [], "planner": [], "robot": []}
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
            t_truth = truth_pub.get(k)
            if t_truth is not None:
                hops["sim"].append(t_truth - float(s["sp_t_meas"]))
                hops["estimator"].append(t_state - t_truth)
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


CARRYING = ("TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE")  # gait phases on taut cables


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
    for st in log.status:
        g = st.get("data", {}).get("guidance")
        if g:
            guidance = g
    net = _forward(walk_steps, guidance)
    path_len = (float(np.sum(np.linalg.norm(np.diff(G[:, :2], axis=0), axis=1)))
                if len(t) > 1 else 0.0)
    net_d = 0.0
    if len(t):  # the object's own displacement, start to end, along the first heading
        h0 = float(q[0, 2]) + math.pi / 2
        net_d = float((D[-1, :2] - D[0, :2]) @ np.array([math.cos(h0), math.sin(h0)]))
    ext = np.array([abs(r["extreme"]) for r in walk_steps if r.get("extreme") is not None])
    if len(ext) == 0 and len(t):
        ext = _amplitudes(t, q[:, 4], t0, t1)
    lat = _latency(log)
    fell = any(r.get("fell") for r in log.truth) or bool(
        len(q) and np.max(np.abs(q[:, 3])) > math.radians(80.0))
    health = {}
    decode_errors = 0
    for (svc, _pid), h in log.health.items():  # first-seen order: incarnations in turn
        prev = health.get(svc)
        cur = {k: h.get(k, 0) for k in ("msgs_in", "msgs_out", "decode_errors",
                                        "deadline_misses")}
        cur["counters"] = h.get("counters", {})
        cur["sched"] = h.get("sched", "")
        cur["restarts"] = 0
        if prev is not None:  # restarted: counters of every incarnation add up
            cur["restarts"] = prev["restarts"] + 1
            for k in ("msgs_in", "msgs_out", "decode_errors", "deadline_misses"):
                cur[k] += prev[k]
            for k, v in prev["counters"].items():
                cur["counters"][k] = cur["counters"].get(k, 0) + v
        health[svc] = cur
    decode_errors = sum(h["decode_errors"] for h in health.values())
    robots = {}
    for rid, states in sorted(log.robot_states.items()):
        pos = np.array([s["position"] for s in states])
        robots[rid] = {"states": len(states), "setpoints": log.setpoints.get(rid, 0),
                       "holding_samples": sum(1 for s in states if s.get("holding")),
                       "rejected": max((s.get("rejected", 0) for s in states), default=0),
                       "travel_m": float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
                       if len(pos) > 1 else 0.0}
        rms, n = _tracking_error(states, log.setpoint_rows.get(rid, []))
        robots[rid]["tracking_error_m_rms"] = rms
        robots[rid]["tracking_samples"] = n
        robots[rid].update(_vehicle(states, log.setpoint_rows.get(rid, [])))
    walk = (t >= t0) & (t <= t1) if len(t) else np.zeros(0, bool)
    phases = []
    for s in log.status:
        if not phases or phases[-1] != s.get("phase"):
            phases.append(s.get("phase"))
    last_status = log.status[-1]["data"] if log.status else {}
    report = {
        "steps": steps,
        "net_forward_m": net,
        "forward_per_step_m": net / (steps - 1) if steps > 1 else 0.0,
        "amplitude_deg_mean": float(np.degrees(ext.mean())) if len(ext) else 0.0,
        "amplitude_deg_std": float(np.degrees(ext.std())) if len(ext) else 0.0,
        "latency_ms_p50": float(np.percentile(lat, 50) * 1e3) if len(lat) else None,
        "latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if len(lat) else None,
        "decode_errors": int(decode_errors),
        "fell": bool(fell),
        "robots": robots,
        "motion_source": src,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "walk_steps": int(last_status.get("walk_steps", 0) or 0) if last_status else 0,
        "g_path_m": path_len,
        "object_displacement_m": net_d,
        "all_steps": len(records),
        "energy_osc_mean_j": float(e_osc[walk].mean()) if walk.any() else 0.0,
        "energy_desired_j": last_status.get("energy_desired") if last_status else None,
        "phases": phases,
        "abort_reasons": last_status.get("reasons", []) if last_status else [],
        "latency_samples": int(len(lat)),
        "latency_hops_ms": _latency_hops(log),
        "health": health,
        "log_complete": log.complete,
        "log_files": [f.name for f in log.files],
        "topics": dict(log.topics),
    }
    return report


def markdown(report: dict[str, Any], plots: list[str] | None = None) -> str:
    """report.md: the table, the counters and the plots."""
    r = report
    lines = ["# rockwalk run report", "",
             "| steps | net forward (m) | per step (m) | amplitude (deg) | fell |",
             "|---|---|---|---|---|",
             f"| {r['steps']} | {r['net_forward_m']:.3f} | {r['forward_per_step_m']:.4f} | "
             f"{r['amplitude_deg_mean']:.1f} ± {r['amplitude_deg_std']:.1f} | {r['fell']} |", ""]
    lat = ("n/a" if r["latency_ms_p50"] is None else
           f"p50 {r['latency_ms_p50']:.2f} ms, p99 {r['latency_ms_p99']:.2f} ms "
           f"({r['latency_samples']} setpoints)")
    hops = r.get("latency_hops_ms") or {}
    if hops:
        lat += " — per hop p50/p99: " + ", ".join(
            f"{k} {v['p50']:.2f}/{v['p99']:.2f}" for k, v in hops.items())
    lines += [f"- latency measurement -> setpoint at the robot: {lat}",
              f"- oscillation energy while walking: {r['energy_osc_mean_j']:.4f} J "
              f"(desired {r['energy_desired_j']})",
              f"- phases: {' -> '.join(str(p) for p in r['phases'])}",
              f"- abort reasons: {r['abort_reasons'] or 'none'}",
              f"- decode errors: {r['decode_errors']}; log complete: {r['log_complete']}; "
              f"motion from {r['motion_source']}", "",
              "| service | in | out | decode errors | deadline misses | restarts | counters |",
              "|---|---|---|---|---|---|---|"]
    for name, h in r["health"].items():
        lines.append(f"| {name} | {h['msgs_in']} | {h['msgs_out']} | {h['decode_errors']} | "
                     f"{h['deadline_misses']} | {h['restarts']} | {json.dumps(h['counters'])} |")
    lines += ["", "| robot | states | setpoints | holding samples | rejected | travel (m) |",
              "|---|---|---|---|---|---|"]
    for rid, rb in r["robots"].items():
        lines.append(f"| {rid} | {rb['states']} | {rb['setpoints']} | {rb['holding_samples']} |"
                     f" {rb['rejected']} | {rb['travel_m']:.3f} |")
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
