"""Closed-loop simulation of rock-and-walk in one process: the Gait planner driving the 3D DAE
through robot models, faster than real time.

Per chunk (default 10 ms, the state rate 100 Hz): the observer turns the true DAE state into the
ObjectState the planner sees (truth, or truth plus IMU-grade noise, or a plugged-in estimator),
the planner updates; the C trajectory is sampled at the DAE's RK4 points (t, t + dt/2, t + dt),
passed through each robot's latency and first-order lag, and C of the DAE is where the robots
hold it (caging: C = robot + offset; cables: `planner.allocation.c_from_robots`). The DAE runs at
1 kHz with `dynamics.dae.rk4_run`. Rolling resistance c_spin is calibrated by simulation so that
a free step loses the fraction `loss` of the oscillation energy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from dynamics import dae
from dynamics.energy import (
    amplitude_energy,
    equilibrium_potential,
    mechanical_energy,
    oscillation_energy,
)
from dynamics.kinematics import configuration, consistent_velocity, points
from dynamics.object import ObjectModel
from dynamics.state import ObjectState
from dynamics.walk import circle_fit, stride
from planner.gait import CSample, Gait, GaitConfig
from planner.heading import heading_of, wrap
from planner.settings import CABLES, CAGING, SETTINGS  # noqa: F401 - re-exported
from sim.robot_model import RobotModel

Observer = Callable[[float, np.ndarray], ObjectState]

# IMU-grade noise on the state the planner sees (1 sigma): attitude 0.3 deg, body rates
# 0.6 deg/s, position of D 2 mm (mocap), its velocity 1 cm/s
NOISE_Q = np.array([2e-3, 2e-3, math.radians(0.3), math.radians(0.3), math.radians(0.3)])
NOISE_QD = np.array([1e-2, 1e-2, math.radians(0.6), math.radians(0.6), math.radians(0.6)])


def free_loss(obj: ObjectModel, nutation_deg: float, amplitude_deg: float, c_spin: float,
              dt: float = 1e-3) -> float:
    """Fraction of the oscillation energy lost over one free step (C held) with damping c_spin."""
    q = configuration(obj, np.zeros(3), nutation=math.radians(nutation_deg),
                      phi=math.radians(amplitude_deg))
    y = np.concatenate([q, consistent_velocity(obj, q, 0.0)])
    e0 = oscillation_energy(obj, y[:5], y[5:])
    c = dae.c_position(q, obj.params)
    n = int(3.0 / dt)
    refs = np.zeros((n, 3, 6))
    refs[:, :, 0] = c[0]
    refs[:, :, 1] = c[1]
    traj = np.empty((n, 10))
    dae.rk4_run(y, np.array(obj.params), refs, np.zeros(3), c_spin, dt, traj, np.empty((0, 4)),
                np.empty(0))
    pd = traj[:, 9]
    k0 = 20
    neg = np.where(pd[k0:] < 0)[0]
    if len(neg) == 0:
        return math.nan
    start = k0 + neg[0]
    turn = np.where(pd[start:] >= 0)[0]
    if len(turn) == 0:
        return 1.0
    k = start + turn[0]
    return 1.0 - oscillation_energy(obj, traj[k, :5], traj[k, 5:]) / e0


@lru_cache(maxsize=128)
def calibrate_c_spin(obj: ObjectModel, nutation_deg: float, amplitude_deg: float,
                     loss: float) -> float:
    """c_spin (N m s) with `loss` of the oscillation energy lost per free step, by secant
    iteration on simulated free steps (the loss is nearly linear in c_spin)."""
    if not 0.0 <= loss < 0.9:
        raise ValueError(f"loss per step must be in [0, 0.9), got {loss}")
    if loss == 0.0:
        return 0.0
    c0 = 1e-3 * obj.mass * obj.radius
    l0 = free_loss(obj, nutation_deg, amplitude_deg, c0)
    c1 = c0 * loss / max(l0, 1e-9)
    for _ in range(8):
        l1 = free_loss(obj, nutation_deg, amplitude_deg, c1)
        if abs(l1 - loss) < 1e-4 * max(loss, 1e-3):
            break
        c0, c1, l0 = c1, c1 + (loss - l1) * (c1 - c0) / (l1 - l0) if l1 != l0 else c1, l1
    return float(c1)


@dataclass
class SimConfig:
    """The simulated world and robots."""

    setting: str = "single-arm-caging"
    loss: float = 0.04           # fraction of the oscillation energy lost per free step
    latency_ms: float = 0.0      # actuation latency of each robot
    lag: float = 0.02            # first-order lag of each robot (s)
    noise: bool = False          # IMU-grade noise on the state the planner sees
    seed: int = 0
    dt: float = 1e-3             # DAE step (1 kHz)
    chunk: int = 10              # DAE steps per planner update (state rate 1 / (chunk dt))
    record_every: int = 1        # keep every n-th chunk in the time series
    alloc_every: int = 10        # robot targets / cable tensions every n-th chunk (10 Hz)
    team: dict = field(default_factory=dict)  # planner.allocation.team_for_setting options

    def validate(self) -> None:
        if self.setting not in SETTINGS:
            raise ValueError(f"unknown setting '{self.setting}'; one of {', '.join(SETTINGS)}")
        if not 0.0 <= self.loss < 0.9:
            raise ValueError(f"loss must be in [0, 0.9), got {self.loss}")
        if self.latency_ms < 0:
            raise ValueError(f"latency must be >= 0 ms, got {self.latency_ms}")
        if not (self.dt > 0 and self.chunk >= 1):
            raise ValueError("dt must be > 0 and chunk >= 1")


@dataclass
class SimResult:
    """Time series (at the state rate) and the summary figures of one run."""

    t: np.ndarray
    y: np.ndarray            # (n, 10) true state
    c: np.ndarray            # (n, 3) C
    g: np.ndarray            # (n, 3) contact point G
    energy: np.ndarray       # (n,) E = T + V
    energy_osc: np.ndarray   # (n,) oscillation energy
    phase: list[str]
    summary: dict = field(default_factory=dict)


def truth_observer(obj: ObjectModel, noise: bool = False, seed: int = 0) -> Observer:
    """ObjectState from the true state, optionally with IMU-grade noise."""
    rng = np.random.default_rng(seed)
    params = obj.params

    def observe(t: float, y: np.ndarray) -> ObjectState:
        q = y[:5].copy()
        qd = y[5:].copy()
        if noise:
            q += rng.normal(0.0, NOISE_Q)
            qd += rng.normal(0.0, NOISE_QD)
        D, CM, C, G = (np.empty(3) for _ in range(4))
        dae.points(*q.tolist(), *params, D, CM, C, G)
        e = mechanical_energy(obj, q, qd)
        eo = e - equilibrium_potential(obj, float(C[2]))  # = oscillation_energy(obj, q, qd)
        return ObjectState(t=t, q=q, qd=qd, G=G, D=D, C=C, energy=e,
                           energy_osc=eo, energy_std=0.0, valid=True)

    return observe


class _LocalCaging:
    """Stand-in for planner.allocation for the caging settings: one robot, C = robot + offset
    (offset zero: the simulated end-effector point is C)."""

    def __init__(self) -> None:
        self.offset = np.zeros(3)

    def robot_targets(self, c: np.ndarray) -> list[np.ndarray]:
        return [c - self.offset]

    def c_from_robots(self, positions: list[np.ndarray]) -> np.ndarray:
        return positions[0] + self.offset


class ClosedLoopSim:
    """Gait + robots + 3D DAE. `run(...)` from upright to walking and back."""

    def __init__(self, obj: ObjectModel, gait_config: GaitConfig | None = None,
                 sim_config: SimConfig | None = None, observer: Observer | None = None,
                 c0: np.ndarray | None = None, psi0: float = 0.0) -> None:
        self.obj = obj
        self.gcfg = gait_config or GaitConfig()
        self.scfg = sim_config or SimConfig()
        self.scfg.validate()
        self.gcfg.validate()
        self.p = np.array(obj.params)
        self.c_spin = calibrate_c_spin(obj, float(self.gcfg.nutation),
                                       float(self.gcfg.amplitude), float(self.scfg.loss))
        c0 = np.zeros(3) if c0 is None else np.asarray(c0, float)
        q = configuration(obj, c0, nutation=math.radians(self.gcfg.upright), psi=psi0)
        self.y = np.concatenate([q, consistent_velocity(obj, q, 0.0)])
        self.t = 0.0
        self.c = points(obj, q)["C"]
        self.observer = observer or truth_observer(obj, self.scfg.noise, self.scfg.seed)
        self.gait = Gait(obj, self.gcfg, self.c)
        self.team = None
        self._alloc = None
        try:
            from planner import allocation
            self._alloc = allocation
            self.team = allocation.team_for_setting(self.scfg.setting, obj,
                                                    math.radians(self.gcfg.nutation),
                                                    **self.scfg.team)
            self.formation = allocation.FormationHeading(allocation.heading_from_psi(
                float(q[2])))
        except ImportError:  # pragma: no cover - before the cables module landed
            if self.scfg.setting not in CAGING:
                raise ValueError(
                    f"setting '{self.scfg.setting}' needs planner.allocation") from None
            self._local = _LocalCaging()
        except ValueError as e:
            raise ValueError(f"{self.scfg.setting}: {e}") from None
        lat = self.scfg.latency_ms * 1e-3
        # the robots hold C as a rigid formation (caging: C = robot + offset; cables: the
        # anchors of the allocation around C), so one first-order lag with latency models how
        # C follows its target; each robot's target, the cable tensions and slack come from
        # planner.allocation at the state rate
        self.robots = [RobotModel(self.c, self.scfg.lag, lat)]
        self.robot_targets: list = []
        self.slack_chunks = 0
        self.tension_max = 0.0
        self.alloc_errors = 0
        self.alloc_calls = 0
        self._chunks = 0
        self.latency = lat
        self._refs = np.empty((self.scfg.chunk, 3, 6))
        self.stats = np.zeros(dae.N_STATS)  # the rolling invariants (dae.rk4_run)
        self.fell = False
        self.fall_reason = ""
        self._rec: dict[str, list] = {k: [] for k in ("t", "y", "c", "g", "e", "eo", "ph")}
        self.wall = 0.0

    # ------------------------------------------------------------------ stepping
    def step_chunk(self) -> None:
        """Advance one planner update and `chunk` DAE steps."""
        s = self.scfg
        dt, n = s.dt, s.chunk
        state = self.observer(self.t, self.y)
        self.gait.update(state)
        h = 0.5 * dt
        ts = self.t + h * np.arange(2 * n + 1) - self.latency
        r, rd, _ = self.gait.traj.eval_many(ts)
        rob = self.robots[0]
        cp, v, a = rob.track(r, rd, h)
        self._chunks += 1
        if self._alloc is not None and self._chunks % s.alloc_every == 0:
            self._allocate(state, cp[0], v[0])
        refs = self._refs
        for j in range(3):
            sl = slice(j, j + 2 * n, 2)
            refs[:, j, 0:2] = cp[sl, :2]
            refs[:, j, 2:4] = v[sl, :2]
            refs[:, j, 4:6] = a[sl, :2]
        dae.rk4_run(self.y, self.p, refs, np.zeros(3), self.c_spin, dt, np.empty((0, 10)),
                    np.empty((0, 4)), self.stats)
        self.t += n * dt
        if not math.isfinite(float(self.y.sum())):
            self.fell = True
            self.fall_reason = "DAE state not finite"
        elif abs(self.y[4]) > math.radians(85) or not 0.0 < self.y[3] < math.radians(80):
            self.fell = True
            self.fall_reason = (f"object fell (nutation {math.degrees(self.y[3]):.1f} deg, "
                                f"spin {math.degrees(self.y[4]):.1f} deg)")

    def _allocate(self, state: ObjectState, c: np.ndarray, v: np.ndarray) -> None:
        """Per-robot targets for C where the robots hold it now, with the force the object
        needs at C (from the DAE multipliers); tracks the cable tensions and slack."""
        al = self._alloc
        ref = self._refs[-1, 2] if self.t > 0 else np.array([c[0], c[1], 0, 0, 0, 0.0])
        _, lam = dae.accelerations(self.y, self.p, np.ascontiguousarray(ref), np.zeros(3),
                                   self.c_spin, 0.0)
        q, qd = self.y[:5], self.y[5:]
        P = points(self.obj, q)
        cz = np.array([c[0], c[1], P["C"][2]])
        try:
            F = al.force_at_c(self.obj, q, qd, lam)
            tg = al.allocate(self.team, CSample(self.t, cz, np.array([v[0], v[1], 0.0]),
                                                np.zeros(3)),
                             F, self.formation.update(self.t, float(q[2]), float(q[3])),
                             g_point=P["G"])
        except ValueError:
            self.alloc_errors += 1
            return
        self.robot_targets = tg
        self.alloc_calls += 1
        if any(getattr(t, "slack", False) for t in tg):
            self.slack_chunks += 1
        self.tension_max = max(self.tension_max, max(t.tension_n for t in tg))

    def _record(self) -> None:
        self._rec["t"].append(self.t)
        self._rec["y"].append(self.y.copy())
        self._rec["ph"].append(self.gait.phase)

    def _finish_record(self) -> dict:
        """Points and energies of the recorded states (computed once, after the run)."""
        rec = self._rec
        ys = np.array(rec["y"]) if rec["y"] else np.zeros((0, 10))
        cs, gs, es, eos = [], [], [], []
        for y in ys:
            P = points(self.obj, y[:5])
            e = mechanical_energy(self.obj, y[:5], y[5:])
            cs.append(P["C"])
            gs.append(P["G"])
            es.append(e)
            eos.append(e - equilibrium_potential(self.obj, float(P["C"][2])))
        return {"y": ys, "c": np.array(cs).reshape(-1, 3), "g": np.array(gs).reshape(-1, 3),
                "e": np.array(es), "eo": np.array(eos)}

    def run(self, steps: int, guidance: dict | None = None, max_time: float | None = None,
            progress: Callable[[int], None] | None = None, settle: float = 0.3) -> SimResult:
        """Upright -> walk `steps` steps (or until a waypoint) -> upright. guidance: one of
        {"heading": deg} {"waypoint": (x, y)} {"circle": radius}."""
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        g = self.gait
        half = 1.0
        max_time = max_time or (150.0 + self.gcfg.tip_time + self.gcfg.raise_time
                                + 2.5 * half * steps)
        w0 = time.perf_counter()
        k = 0
        started = False
        last_steps = 0
        while self.t < max_time:
            if not started and self.t >= settle:
                state = self.observer(self.t, self.y)
                g.update(state)
                if guidance:
                    self._apply_guidance(guidance)
                r = g.command("start", self.t, steps=steps)
                if not r.get("ok"):
                    raise RuntimeError(f"gait refused to start: {r}")
                started = True
            self.step_chunk()
            if k % self.scfg.record_every == 0:
                self._record()
            k += 1
            if progress is not None and g.walk_steps != last_steps:
                progress(g.walk_steps - last_steps)
                last_steps = g.walk_steps
            if self.fell or g.phase == "ABORT":
                break
            if started and g.phase == "IDLE":
                # settle a moment upright
                for _ in range(int(0.3 / (self.scfg.dt * self.scfg.chunk))):
                    self.step_chunk()
                    self._record()
                break
        self.wall = time.perf_counter() - w0
        fin = self._finish_record()
        res = SimResult(np.array(self._rec["t"]), fin["y"], fin["c"], fin["g"], fin["e"],
                        fin["eo"], list(self._rec["ph"]))
        res.summary = self.summary(res)
        return res

    def _apply_guidance(self, guidance: dict) -> None:
        g = self.gait
        t = self.t
        if "heading" in guidance and guidance["heading"] is not None:
            r = g.command("heading", t, deg=float(guidance["heading"]))
        elif "waypoint" in guidance and guidance["waypoint"] is not None:
            x, y = guidance["waypoint"]
            r = g.command("waypoint", t, x=float(x), y=float(y))
        elif "circle" in guidance and guidance["circle"] is not None:
            r = g.command("circle", t, radius=float(guidance["circle"]))
        else:
            return
        if not r.get("ok"):
            raise ValueError(r.get("error", "bad guidance"))

    # ------------------------------------------------------------------ figures
    def summary(self, res: SimResult) -> dict:
        g = self.gait
        walk = [s for s in g.steps if s.phase == "WALK"]
        amps = np.array([abs(math.degrees(s.extreme)) for s in walk])
        ed = g.e_desired
        # energy error once the controller has settled on the WALK tilt direction (5 steps)
        settled = walk[5:] if len(walk) > 8 else walk
        eerr = np.array([(ed - s.energy) / ed for s in settled])
        # the stride of the object's contact point (dynamics.walk, as `rockwalk report`)
        herr = []
        guid = g.heading_ctl.guidance
        cmd = math.degrees(guid.heading) if guid is not None and guid.mode == "heading" \
            else None
        st = stride(res.t, res.g, [s.t for s in walk], cmd)
        fwd = st.net_forward_m
        # heading error: the commanded heading minus the direction in which the contact point
        # G walked (the midpoints of its chords between successive ends of step) over windows
        # of 10 steps, once the heading has first been acquired (the swing-up leaves the object
        # turned). G, not C': at a large nutation every turn of the object about G swings C'
        # sideways by L sin(theta) times the turn, more than the walk moves G
        if len(walk) > 12:
            cs = np.array([self._true_point(res.g, res, s.t) for s in walk])
            gp = 0.5 * (cs[1:] + cs[:-1])
            errs = []
            for i in range(len(gp) - 10):
                d = gp[i + 10] - gp[i]
                ref = self._desired_heading_at(walk[i + 1])
                errs.append(abs(math.degrees(wrap(ref - math.atan2(d[1], d[0])))))
            # settled: the first of 10 windows in a row within 2 deg (at the latest step 60)
            settle = min(60, len(errs))
            for i in range(len(errs) - 10):
                if max(errs[i:i + 10]) < 2.0:
                    settle = min(settle, i)
                    break
            herr = errs[settle:]
            self.heading_settled_step = settle
        n = len(walk)
        sim_time = self.t
        out = {
            **st.as_dict(),
            "speed_m_s": fwd / st.span_s if st.span_s > 0 else 0.0,
            "amplitude_deg_mean": float(amps.mean()) if n else 0.0,
            "amplitude_deg_std": float(amps.std()) if n else 0.0,
            "energy_error_rel_rms": float(np.sqrt(np.mean(eerr**2))) if n else math.nan,
            "heading_error_deg_max": float(max(herr)) if herr else math.nan,
            "heading_settled_step": getattr(self, "heading_settled_step", None),
            "fell": bool(self.fell or g.phase == "ABORT"),
            "phases": list(g.phases),
            "realtime_factor": sim_time / self.wall if self.wall > 0 else math.inf,
            "reasons": list(g.reasons) + ([self.fall_reason] if self.fall_reason else []),
            "c_spin": self.c_spin,
            "setting": self.scfg.setting,
            "robots": len(self.team.robots) if self.team is not None else 1,
            "slack_fraction": self.slack_chunks / max(1, self.alloc_calls),
            "tension_max_n": self.tension_max,
            "allocation_errors": self.alloc_errors,
            "sim_time_s": sim_time,
            "final_phase": g.phase,
            "energy_desired_j": ed,
            "mode": guid.mode if guid else None,
        }
        out.update(rolling_invariants(self.stats))
        if guid is not None and guid.mode == "waypoint":
            # C' when the gait left WALK (the raise afterwards moves C back over G)
            ph = np.array(res.phase)
            idx = np.where(ph == "WALK")[0]
            k = idx[-1] if len(idx) else len(res.c) - 1
            out["waypoint_miss_m"] = float(np.hypot(*(np.array(guid.target) - res.c[k, :2])))
            out["waypoint_miss_final_c_m"] = float(np.hypot(*(np.array(guid.target)
                                                              - res.c[-1, :2])))
            out["waypoint_reached"] = bool(g.heading_ctl.reached)
        if guid is not None and guid.mode == "circle" and walk:
            cs = np.array([self._true_c(res, s.t) for s in walk])
            out.update(circle_fit(cs, guid.target, guid.radius).as_dict())
        return out

    @staticmethod
    def _true_c(res: SimResult, t: float) -> np.ndarray:
        """True C' (horizontal C) at time t from the recorded run (the metrics use the truth,
        not the planner's possibly noisy view)."""
        return ClosedLoopSim._true_point(res.c, res, t)

    @staticmethod
    def _true_point(pts: np.ndarray, res: SimResult, t: float) -> np.ndarray:
        """The horizontal position of a recorded point track (res.c, res.g) at time t."""
        k = int(np.clip(np.searchsorted(res.t, t), 0, len(res.t) - 1))
        return pts[k, :2]

    def _desired_heading_at(self, step) -> float:
        g = self.gait.heading_ctl.guidance
        if g is not None and g.mode == "heading":
            return g.heading
        hd = step.heading + step.heading_error
        if math.isfinite(hd):
            return hd
        return heading_of(0.0)


def rolling_invariants(stats: np.ndarray) -> dict:
    """The world's rolling invariants from `dae.rk4_run`'s stats: slip_ratio (the contact
    point's path on the floor over the arc its rim rolled through: 1 while it rolls without
    slipping), the largest constraint residuals the projection found and the translation it
    made (slide_m)."""
    arc = float(stats[dae.STAT_ARC])
    return {"slip_ratio": float(stats[dae.STAT_PATH]) / arc if arc > 0 else math.nan,
            "contact_path_m": float(stats[dae.STAT_PATH]), "rim_arc_m": arc,
            "constraint_residual_max": float(stats[dae.STAT_RES_C]),
            "velocity_residual_max": float(stats[dae.STAT_RES_V]),
            "slide_m": float(stats[dae.STAT_SLIDE])}


def straight_heading(psi: float) -> float:
    """The walking heading (deg) of an object with precession psi."""
    return math.degrees(wrap(heading_of(psi)))


def amplitude_for(obj: ObjectModel, nutation_deg: float, energy: float) -> float:
    """Inverse of amplitude_energy by bisection (deg)."""
    lo, hi = 0.0, 80.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if amplitude_energy(obj, math.radians(nutation_deg), math.radians(mid)) < energy:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
