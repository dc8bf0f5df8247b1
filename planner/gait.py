"""The rock-and-walk gait (Sec. V-B): state machine, energy, nutation and heading control, and
the trajectory of the control point C it produces.

    IDLE -> TIP_FORWARD -> SWING_UP -> WALK -> STOP -> RAISE -> IDLE,   any -> ABORT (safe hold)

- TIP_FORWARD: C moves along the lean direction x_g until the nutation reaches its target
  (nutation control applied to the upright object, Sec. V-B3).
- SWING_UP / WALK: at the end of every step (spin rate crossing zero at an extreme) a tilt of
  C, alternating sides, of the size given by the energy controller (eq. 8); at the middle of
  every step (spin crossing zero) a nutation correction along x_g. In WALK the heading
  controller lessens one side's tilts to steer. The tilt direction comes from the model
  (planner.pumping): in SWING_UP the steepest pumping at the current amplitude (along y_g for
  large-steel as in the paper; the slimmer presets pump mostly along x_g), in WALK the direction
  that spends a tilt budget on turning the object about G, which is what makes the zigzag of G
  advance (see `_walk_direction`); `tilt_mode="y_g"` keeps the paper's pure y_g tilts.
  Durations are capped by the measured step time, so fast objects (the moai) are served too.
- STOP: tilts toward the equilibrium take the energy out; RAISE: once the rocking has died down,
  C moves back until the object stands upright again.
- ABORT: C is brought to rest where it is and held, when the state leaves its envelope (nutation
  or spin out of bounds, slip or lift-off at G judged from the contact force, stale state).

Pure: time comes in with the state (`update`) and with `sample(t)`; no clocks. The height of C is
not the planner's to choose (it follows the object, C being the body point (R, 0, L)), but a robot
that holds C rigidly must be sent it: with `c_height = "contact"` the samples put C on the sphere
about the contact point G through the measured C (the body point at G is at rest while the object
rolls, so C's velocity is normal to GC), with the height's rate and acceleration; "measured" sends
the height last measured with zero vertical rate (before: a taut cable then held C at the old
height during a move, and the tip-forward crept instead of tipping).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from dynamics.energy import amplitude_energy, oscillation_energy
from dynamics.kinematics import height_about_contact, points
from dynamics.object import ObjectModel
from dynamics.state import ObjectState
from estimator.events import StepDetector, StepEvent
from planner.energy_control import EnergyController
from planner.heading import Guidance, HeadingController, heading_of, wrap
from planner.trajectory import CTrajectory, Move, min_jerk_duration
from planner.wrench import contact_force_at_g, friction_usage, lateral_limits, tilt_frame

PHASES = ("IDLE", "TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE", "ABORT")
_MOVING = ("TIP_FORWARD", "SWING_UP", "WALK", "STOP", "RAISE")
# steps over which the contact point's walk gives the direction of travel
TRAVEL_WINDOW = 8
# standard errors by which a point's fitted walk must stand out to count as its travel
SIGNIFICANCE = 3.0


@dataclass
class CSample:
    """The C trajectory sampled at time t (world frame, SI)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@dataclass
class GaitConfig:
    """Parameters of the gait (angles in degrees, SI otherwise)."""

    nutation: float = 20.0            # nutation target theta_d at phi = 0 (deg)
    amplitude: float = 40.0           # spin amplitude setpoint (deg) -> E_d
    upright: float = 3.0              # nutation of the upright pose (deg; the model needs > 0)
    friction: float = 0.5             # friction coefficient at G (wrench cone, slip judgement)
    loss_guess: float = 0.04          # energy loss per free step assumed for the feed-forward
    u_max: float = 0.18               # largest tilt in WALK (m)
    tilt_budget: float = 0.13         # WALK tilt size the direction is chosen for (m)
    u_max_swingup: float = 0.15       # largest tilt in SWING_UP (m)
    tilt_angle: float | None = None   # WALK tilt direction (deg from y_g toward x_g, at
    #                                   phi < 0); None: the model's steepest pumping
    u_stop: float = 0.05              # largest energy-removing tilt in STOP (m)
    kick: float = 0.08                # first tilt of the swing-up (m)
    poles: tuple[float, float, float] = (0.85, 0.85, 0.0)   # energy error poles per step
    identify: bool = True             # RLS identification of eq. 7
    tilt_mode: str = "model"          # "model": along the model's steepest pumping; "y_g": paper
    tilt_time: float = 0.2            # shortest tilt duration (s); lengthened by the wrench cone
    a_max_robot: float = 15.0         # the robot's largest acceleration of C (m/s^2)
    c_accel_max: float = 0.0          # > 0: every move of C (tilt, nutation, tip, raise, halt)
    #                                   is stretched so that the superposed C target stays
    #                                   within this acceleration (m/s^2) and v_max: for arms
    #                                   (planner.trajectory.CTrajectory.add_limited); 0: off
    nutation_time: float = 0.3        # duration of a nutation correction (s)
    nutation_gain: float = 1.0        # fraction of the nutation error corrected per middle
    tip_time: float = 3.0             # tip-forward duration (s)
    raise_time: float = 3.0           # raise-upright duration (s)
    swingup_tolerance: float = 0.1    # WALK once E >= (1 - tol) E_d
    stop_amplitude: float = 2.5       # RAISE once the amplitude is below (deg)
    # the heading loop, tuned on 400-step walks with IMU noise and 50 ms latency (worst
    # heading error after settling over 32 seeds: 2.75 deg, against 3.92 at 1.5 / 4.0 / 0.1)
    heading_gain: float = 3.0         # steer per rad of heading error
    heading_rate_gain: float = 8.0    # steer per rad of heading error change per step
    heading_integral_gain: float = 0.05  # steer per rad-step of summed heading error
    heading_bias_rate: float = 0.05   # per step: learning rate of the travel-direction bias
    steer_max: float = 0.8            # largest fraction by which one side's tilts are lessened
    # which side to lessen for a positive heading error, for WALK tilts whose y_g part points
    # away from the equilibrium (the gait flips it when the WALK direction's y_g part does)
    steer_sign: int = 1
    lookahead: float = 0.25           # guidance lookahead (m)
    waypoint_tolerance: float = 0.05  # waypoint reached within (m)
    v_max: float = 1.0                # largest speed of C (m/s)
    max_nutation: float = 0.0         # envelope (deg); 0: the target nutation + 20, at most 85
    max_spin: float = 80.0            # envelope (deg)
    # below this nutation (deg) the spin is not checked: near upright the rotation about the
    # vertical splits arbitrarily between precession and spin (an estimate's phi wanders there)
    spin_min_nutation: float = 8.0
    stale_after: float = 0.25         # state older than this at sample time -> ABORT (s)
    # slip or lift-off must last this long to ABORT (s): judged on the estimate, so about
    # eight judgements at a 100 Hz state, not one noisy stretch of it
    slip_time: float = 0.15
    # the height of C in the samples: "contact" C on the sphere about G through the measured C
    # (its height follows the planned horizontal motion, as for a robot holding C rigidly);
    # "measured" the height last measured, with zero vertical rate (C's height left free)
    c_height: str = "measured"
    # the heading WALK holds (deg from world x, counter-clockwise), as a `heading` command before
    # the start; None: the heading the object walks off in. Arms on fixed bases reach along one
    # line only: their deployment names its direction
    heading: float | None = None
    check_contact: bool = True        # judge slip/lift-off from the contact force at G
    contact_every: int = 2            # ... at every n-th state update

    @property
    def nutation_envelope(self) -> float:
        """The largest nutation (deg) before ABORT."""
        if self.max_nutation > 0.0:
            return self.max_nutation
        return min(85.0, max(60.0, self.nutation + 20.0))

    def validate(self) -> None:
        if not 0.0 < self.nutation < 80.0:
            raise ValueError(f"nutation must be in (0, 80) deg, got {self.nutation}")
        if not 0.0 < self.amplitude < 75.0:
            raise ValueError(f"amplitude must be in (0, 75) deg, got {self.amplitude}")
        if not 0.0 < self.upright < self.nutation:
            raise ValueError(f"upright ({self.upright}) must be in (0, nutation) deg")
        if not self.friction > 0:
            raise ValueError(f"friction must be > 0, got {self.friction}")
        if self.c_height not in ("contact", "measured"):
            raise ValueError(f"c_height must be 'contact' or 'measured', got {self.c_height!r}")
        if self.tilt_mode not in ("model", "y_g"):
            raise ValueError(f"tilt_mode must be 'model' or 'y_g', got {self.tilt_mode!r}")
        if self.heading is not None and not math.isfinite(self.heading):
            raise ValueError(f"heading must be finite (deg) or left out, got {self.heading}")
        if not 0.0 <= self.loss_guess < 1.0:
            raise ValueError(f"loss_guess must be in [0, 1), got {self.loss_guess}")
        if not (self.c_accel_max >= 0 and math.isfinite(self.c_accel_max)):
            raise ValueError(f"c_accel_max must be >= 0 (0: off), got {self.c_accel_max}")
        for name in ("u_max", "u_stop", "tilt_time", "nutation_time", "tip_time", "raise_time",
                     "v_max", "stale_after"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass
class StepRecord:
    """What happened at one end of step (for reports and plots)."""

    t: float
    step: int
    phase: str
    side: int
    extreme: float          # spin at the extreme (rad)
    energy: float           # E_osc at the end of the step (J)
    tilt: float             # commanded tilt (m, signed: < 0 removes energy)
    steer: float
    heading: float          # walking heading at the last middle (rad)
    heading_error: float    # desired - heading (rad)
    c: np.ndarray = field(default_factory=lambda: np.zeros(3))  # C at the event
    g: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the contact point G


class Gait:
    """The rock-and-walk planner. See the module docstring."""

    def __init__(self, obj: ObjectModel, config: GaitConfig, c0: np.ndarray,
                 kappa0: float | None = None) -> None:
        config.validate()
        self.obj = obj
        self.cfg = config
        self.traj = CTrajectory(np.asarray(c0, float))
        self.theta_d = math.radians(config.nutation)
        self.e_desired = amplitude_energy(obj, self.theta_d, math.radians(config.amplitude))
        # tilt direction and pumping gain prior from the model (planner.pumping): the gradient
        # of the energy change per step w.r.t. the tilt, (along y_g, along x_g) at phi < 0
        from planner.pumping import pumping_gradient
        gy, gx = pumping_gradient(obj, config.nutation, config.amplitude, config.tilt_time)
        if config.tilt_mode == "model":
            norm = math.hypot(gy, gx)
            self.tilt_direction = (gy / norm, gx / norm)
            k_model = norm
        else:
            self.tilt_direction = (math.copysign(1.0, gy), 0.0)
            k_model = abs(gy)
        if kappa0 is None:
            kappa0 = k_model
        self.walk_direction = self._walk_direction(gy, gx)
        # the pumping direction changes with the amplitude for some objects: a small table
        amps = sorted({min(config.amplitude, a) for a in (3.0, 6.0, 10.0, 15.0, 20.0, 25.0,
                                                          30.0, 35.0)} | {config.amplitude})
        self._dir_table = []
        self._grad_table: list[tuple[float, float, float]] = []
        for a in amps:
            ay, ax = pumping_gradient(obj, config.nutation, a, config.tilt_time)
            self._grad_table.append((a, ay, ax))
            if config.tilt_mode == "model":
                n = math.hypot(ay, ax)
                self._dir_table.append((a, ay / n, ax / n))
            else:
                self._dir_table.append((a, math.copysign(1.0, ay), 0.0))
        self.energy = EnergyController(
            kappa0=kappa0, loss0=config.loss_guess * self.e_desired, u_min=0.0,
            u_max=config.u_max, poles=config.poles, identify=config.identify)
        self.energy.set_setpoint(self.e_desired)
        self.detector = StepDetector()
        self.heading_ctl = HeadingController(config.heading_gain, config.heading_rate_gain,
                                             config.steer_max, config.lookahead,
                                             self._steer_sign(), config.heading_integral_gain)
        self._phase = "IDLE"
        self.phases: list[str] = ["IDLE"]
        self.events: list[dict] = []
        self.steps: list[StepRecord] = []
        self.walk_steps = 0
        self.reasons: list[str] = []
        # the swing-up's stall (None: none): when, the energy and amplitude it walked at
        self.stall: dict | None = None
        self.state: ObjectState | None = None
        self._middle_headings: list[float] = []
        self._energy_buf: list[float] = []
        self._steer_debt = 0.0
        self._kick_t = math.inf
        self._pending: tuple | None = None
        self._gpos: list[np.ndarray] = []
        # the directions of travel (`_travel_heading`): of the contact point G (the midpoints
        # of its chords between successive ends of step, which advance by the stride every
        # step) and of C' (averaged over two ends of step)
        self._g_end: np.ndarray | None = None
        self._track_g = TravelTrack(config.heading_bias_rate)
        self._track_c = TravelTrack(config.heading_bias_rate)
        self._hold_after: int | None = None
        self._updates = 0
        self._prev_c: np.ndarray | None = None
        self._kick_side = 1
        self._heading = math.nan
        self._desired: float | None = None
        self._steer = 0.0
        self._c_z = float(np.asarray(c0, float)[2])
        self._pivot: tuple[np.ndarray, float] | None = None  # (G, |GC|) of the last state
        self._slip_since: float | None = None
        self.friction_peak = 0.0  # the most |f_t|/f_n judged at G while the gait moved
        self._last_extreme = 0.0
        self._tip_done_at = math.inf
        self._phase_since = 0.0
        self._target_steps: int | None = None
        if config.heading is not None:
            self.command("heading", 0.0, deg=float(config.heading))

    # ---------------------------------------------------------------- interface
    @property
    def phase(self) -> str:
        return self._phase

    def command(self, name: str, t: float, **args) -> dict:
        """Operator commands: start stop abort reset heading waypoint circle status."""
        try:
            if name == "start":
                if self._phase != "IDLE":
                    return {"ok": False, "error": f"start needs IDLE, phase is {self._phase}"}
                if self.state is None:
                    return {"ok": False, "error": "no object state received yet"}
                if "steps" in args and args["steps"] is not None:
                    self._target_steps = int(args["steps"])
                self._start_tip(t)
                return {"ok": True, "phase": self._phase}
            if name == "stop":
                if self._phase in ("SWING_UP", "WALK"):
                    self._set_phase("STOP", t)
                elif self._phase == "TIP_FORWARD":
                    self._start_raise(t)
                else:
                    return {"ok": False, "error": f"nothing to stop in phase {self._phase}"}
                return {"ok": True, "phase": self._phase}
            if name == "abort":
                self._abort(t, str(args.get("reason", "operator abort")))
                return {"ok": True, "phase": self._phase}
            if name == "reset":
                if self._phase != "ABORT":
                    return {"ok": False, "error": f"reset needs ABORT, phase is {self._phase}"}
                self._set_phase("IDLE", t)
                self.detector.reset()
                return {"ok": True, "phase": self._phase}
            if name == "heading":
                deg = float(args["deg"])
                if not math.isfinite(deg):
                    raise ValueError("heading must be finite")
                pos = self._position()
                self.heading_ctl.set(Guidance("heading", heading=math.radians(deg),
                                              origin=(float(pos[0]), float(pos[1]))))
                if self._phase != "WALK":
                    self._pending = ("heading", math.radians(deg), 0)
                return {"ok": True, "mode": "heading", "deg": deg}
            if name == "waypoint":
                x, y = float(args["x"]), float(args["y"])
                if not (math.isfinite(x) and math.isfinite(y)):
                    raise ValueError("waypoint must be finite")
                self.heading_ctl.set(Guidance("waypoint", target=(x, y),
                                              tolerance=self.cfg.waypoint_tolerance))
                return {"ok": True, "mode": "waypoint", "x": x, "y": y}
            if name == "circle":
                r = float(args["radius"])
                if not (r > 0 and math.isfinite(r)):
                    raise ValueError(f"circle radius must be > 0, got {r}")
                direction = int(args.get("direction", 1))
                if direction not in (1, -1):
                    raise ValueError(f"circle direction must be +1 or -1, got {direction}")
                if self._phase != "WALK" and not ("cx" in args and "cy" in args):
                    # the circle starts where and how the object walks off: placed at WALK
                    self._pending = ("circle", r, direction)
                    self.heading_ctl.set(Guidance("circle", radius=r, direction=direction))
                    return {"ok": True, "mode": "circle", "radius": r, "centre": None}
                pos = self._position()
                h = self._heading if math.isfinite(self._heading) else self._lean_heading()
                if "cx" in args and "cy" in args:
                    centre = (float(args["cx"]), float(args["cy"]))
                else:  # centre to the side so that the circle starts along the heading
                    centre = (pos[0] - direction * r * math.sin(h),
                              pos[1] + direction * r * math.cos(h))
                self.heading_ctl.set(Guidance("circle", target=centre, radius=r,
                                              direction=direction))
                return {"ok": True, "mode": "circle", "radius": r, "centre": list(centre)}
            if name == "status":
                return {"ok": True, **self.status()}
        except (KeyError, TypeError, ValueError) as e:
            return {"ok": False, "error": f"{name}: bad arguments ({e})"}
        return {"ok": False, "error": f"unknown command '{name}'"}

    def status(self) -> dict:
        g = self.heading_ctl.guidance
        last = self.steps[-1] if self.steps else None
        return {
            "phase": self._phase, "phases": list(self.phases), "steps": len(self.steps),
            "walk_steps": self.walk_steps,
            "energy_desired": self.e_desired,
            "energy": last.energy if last else None,
            "energy_error": (self.e_desired - last.energy) if last else None,
            "tilt": last.tilt if last else None,
            "heading_deg": math.degrees(self._heading) if math.isfinite(self._heading) else None,
            "guidance": asdict(g) if g else None,
            "kappa": self.energy.kappa, "u_ff": self.energy.u_ff(),
            "gains": list(self.energy.gains),
            "reasons": list(self.reasons),
            "amplitude_setpoint_deg": float(self.cfg.amplitude),
            "stall": dict(self.stall) if self.stall else None,
            "friction_peak": self.friction_peak,
        }

    def sample(self, t: float) -> CSample:
        """C target at time t. Also the staleness watchdog: a state older than stale_after
        aborts to a hold."""
        if (self.state is not None and self._phase not in ("IDLE", "ABORT")
                and t - self.state.t > self.cfg.stale_after):
            self._abort(t, f"stale state ({t - self.state.t:.3f} s old)")
        p, v, a = self.traj.eval(t)
        h = None
        if self._pivot is not None and self.cfg.c_height == "contact":
            h = height_about_contact(self._pivot[0], self._pivot[1], p, v, a)
        if h is None:
            p[2], v[2], a[2] = self._c_z, 0.0, 0.0
        else:
            p[2], v[2], a[2] = h
        return CSample(t, p, v, a)

    def update(self, state: ObjectState) -> None:
        """Feed one object state (100-1000 Hz)."""
        t = state.t
        if not state.valid:
            return  # staleness is judged in sample() from the last valid state
        q = np.asarray(state.q, float)
        qd = np.asarray(state.qd, float)
        if not math.isfinite(float(q.sum()) + float(qd.sum())):  # any NaN or inf
            return
        self.state = state
        c = np.asarray(state.C, float)
        if not np.any(c):  # the source left C out: from the configuration
            c = points(self.obj, q)["C"]
        self._c_z = float(c[2])
        g = np.asarray(state.G, float)
        if not np.any(g):
            g = points(self.obj, q)["G"]
        self._pivot = (g.copy(), float(np.linalg.norm(c - g)))
        self.traj.fold(t)
        if self._phase in ("IDLE", "ABORT"):
            return
        if not self._envelope_ok(state, t):
            return
        if self._phase in ("SWING_UP", "WALK", "STOP") and not self.traj.busy(t):
            # C at rest: the energy is conserved up to the rolling loss, so its samples over
            # this quiet part of the step average the estimator's noise out
            self._energy_buf.append(oscillation_energy(self.obj, q, qd))
        for ev in self.detector.update(t, state.phi, state.phi_dot):
            self.events.append(ev.to_dict())
            if ev.kind == "end":
                self._on_end(ev, state)
            else:
                self._on_middle(ev, state)
        self._advance(state)

    # ---------------------------------------------------------------- internals
    def _set_phase(self, phase: str, t: float) -> None:
        if phase != self._phase:
            self._phase = phase
            self._phase_since = t
            if not self.phases or self.phases[-1] != phase:
                self.phases.append(phase)

    def _abort(self, t: float, reason: str) -> None:
        if self._phase == "ABORT":
            return
        self.reasons.append(reason)
        self.events.append({"t": t, "kind": "abort", "phase": self._phase, "reason": reason})
        self.traj.halt(t, 0.2, self.cfg.c_accel_max)
        self._set_phase("ABORT", t)

    def _position(self) -> np.ndarray:
        """Where the object is: the foot C' of the control point."""
        if self.state is not None:
            return points(self.obj, np.asarray(self.state.q, float))["C"][:2]
        return self.traj.base[:2].copy()

    def _lean_heading(self) -> float:
        return heading_of(self.state.psi) if self.state is not None else math.pi / 2

    def _envelope_ok(self, state: ObjectState, t: float) -> bool:
        cfg = self.cfg
        if abs(state.theta) > math.radians(cfg.nutation_envelope) or state.theta < 0:
            self._abort(t, f"nutation {math.degrees(state.theta):.1f} deg out of bounds")
            return False
        if abs(state.phi) > math.radians(cfg.max_spin) and \
                state.theta > math.radians(cfg.spin_min_nutation):
            self._abort(t, f"spin {math.degrees(state.phi):.1f} deg out of bounds")
            return False
        self._updates += 1
        if cfg.check_contact and self._updates % cfg.contact_every == 0:
            p, v, a = self.traj.eval(t)
            ref = np.array([p[0], p[1], v[0], v[1], a[0], a[1]])
            y = np.concatenate([state.q, state.qd]).astype(float)
            fg = contact_force_at_g(self.obj, y, ref)
            usage = friction_usage(fg)
            if math.isfinite(usage) and self._phase in _MOVING:
                self.friction_peak = max(self.friction_peak, usage)
            bad = None
            if fg[2] <= 0:
                bad = f"lift-off at G (normal force {fg[2]:.2f} N)"
            elif usage > cfg.friction:
                bad = (f"slip at G (|f_t|/f_n = {usage:.2f} > mu = {cfg.friction}; nutation "
                       f"{math.degrees(state.theta):.1f} deg, spin {math.degrees(state.phi):.1f}"
                       f" deg, C's planned acceleration {math.hypot(a[0], a[1]):.1f} m/s^2)")
            if bad is None:
                self._slip_since = None
            else:
                if self._slip_since is None:
                    self._slip_since = t
                if t - self._slip_since >= cfg.slip_time:
                    self._abort(t, bad)
                    return False
        return True

    def _start_tip(self, t: float) -> None:
        st = self.state
        assert st is not None
        self._set_phase("TIP_FORWARD", t)
        self._nutation_move(t, st, self.theta_d, self.cfg.tip_time, kind="tip")
        self._tip_done_at = t + self.cfg.tip_time

    def _start_raise(self, t: float) -> None:
        st = self.state
        assert st is not None
        self._set_phase("RAISE", t)
        self._nutation_move(t, st, math.radians(self.cfg.upright), self.cfg.raise_time,
                            kind="raise")

    def _nutation_move(self, t: float, st: ObjectState, theta_target: float, duration: float,
                       gain: float = 1.0, kind: str = "nutation") -> None:
        """Move C along x_g so that the nutation at phi = 0 becomes theta_target: with G fixed
        the object turns about y_g, and C's horizontal distance from G is L sin(theta)."""
        L = self.obj.apex_height
        xg, _ = tilt_frame(st.psi)
        pts = points(self.obj, np.asarray(st.q, float))
        # the nutation at phi = 0 for the current height of C
        theta_now = math.acos(min(1.0, max(-1.0, pts["C"][2] / L)))
        if abs(st.phi) < math.radians(5):
            theta_now = st.theta
        # position C so that its horizontal distance from G becomes L sin(theta_target)
        dist = gain * L * (math.sin(theta_target) - math.sin(theta_now))
        # pending nutation moves already account for part of it
        pending = sum(float(m.delta @ xg) for m in self.traj.moves
                      if m.kind in ("nutation", "tip", "raise") and m.t_end > t)
        dist -= pending
        if abs(dist) < 1e-5:
            return
        dur = max(duration, min_jerk_duration(dist, 1e3, self.cfg.v_max))
        self._add_move(Move(t, dur, dist * xg, kind=kind))

    def _add_move(self, move: Move) -> None:
        """Add a move of C; with `c_accel_max` set, stretched to keep the superposed target
        within the robot's acceleration and speed (what an arm can follow)."""
        if self.cfg.c_accel_max > 0:
            self.traj.add_limited(move, self.cfg.c_accel_max, self.cfg.v_max)
        else:
            self.traj.add(move)

    def _measured_energy(self, st: ObjectState) -> float:
        """E_osc at an end of step (dynamics.energy.oscillation_energy, the one definition):
        the mean over the samples since the last move of C ended in this step (the last 20
        at most), or the value now if there are fewer than three."""
        buf, self._energy_buf = self._energy_buf[-20:], []
        if len(buf) >= 3:
            return float(np.mean(buf))
        return oscillation_energy(self.obj, np.asarray(st.q, float), np.asarray(st.qd, float))

    def _on_end(self, ev: StepEvent, st: ObjectState) -> None:
        t = ev.t
        phase = self._phase
        self._last_extreme = ev.extreme
        if phase not in ("SWING_UP", "WALK", "STOP"):
            return
        E = self._measured_energy(st)
        steer = 0.0
        herr = 0.0
        if phase == "STOP":
            # take the energy out with tilts along y_g toward the equilibrium (the x_g part of
            # the pumping direction is parametric and does not reverse cleanly)
            u = -min(self.cfg.u_stop, 0.8 * max(E, 0.0) / max(abs(self._gy_at(ev.extreme)),
                                                            1e-9))
            stop = [s.energy for s in self.steps if s.phase == "STOP"]
            if len(stop) >= 4 and E >= 0.9 * stop[-4]:
                # the tilts no longer take energy out (a robot lagging its target turns them
                # into pumping): hold C still and let the rolling loss damp the rest
                u = 0.0
        else:
            self.energy.u_max = self.cfg.u_max_swingup if phase == "SWING_UP" else self.cfg.u_max
            u = self.energy.tilt(E)
            if phase == "SWING_UP":
                # no overshoot: at most the tilt that closes the gap in one step by eq. 7
                gap = self.e_desired - E - self.energy.rls.c
                u = min(u, max(gap, 0.0) / self.energy.kappa)
            self._gpos = (self._gpos + [self._guidance_position(st)])[-10:]
            self._prev_c = self.traj.eval(t)[0][:2]
            self._record_travel(st)
            d = self._track_g.displacement()
            if (phase == "WALK" and self.heading_ctl.guidance is None
                    and self._hold_after is not None and self.walk_steps >= self._hold_after
                    and math.isfinite(self._heading)):
                # hold the direction in which the contact point walked over the window, or,
                # when its walk is lost in the noise of G (a stride of a few mm against an
                # estimate good to a cm), the heading of travel the lean gives
                pos = self._gpos[-1]
                held = (math.atan2(d[1], d[0]) if d is not None
                        else self._track_g.heading(self._heading))
                self.heading_ctl.set(Guidance("heading", heading=held,
                                              origin=(float(pos[0]), float(pos[1]))))
                self._hold_after = None
            if phase == "WALK":
                pos = self._guidance_position(st)
                self._desired = self.heading_ctl.desired_heading(pos)
                if math.isfinite(self._heading):
                    steer, _ = self.heading_ctl.steer(self._travel_heading(), self._desired)
                    herr = self._heading_error()
                # lessen this side's tilt when the steer asks for it
                if steer * ev.side > 0:
                    # lessen this side; the tilt held back is added to the next (other side)
                    # tilt, so steering leaves the energy balance alone and the energy loop
                    # need not react to it
                    self._steer_debt = u * abs(steer)
                    u *= 1.0 - abs(steer)
                elif self._steer_debt > 0:
                    u = min(u + self._steer_debt, self.cfg.u_max)
                    self._steer_debt = 0.0
        self._steer = steer
        self.steps.append(StepRecord(t, ev.index, phase, ev.side, ev.extreme, E, u, steer,
                                     self._travel_heading() if math.isfinite(self._heading)
                                     else math.nan, herr, points(self.obj, st.q)["C"],
                                     self._contact(st)))
        if phase == "WALK":
            self.walk_steps += 1
        self._tilt(t, st, ev.side, u)

    def _guidance_position(self, st: ObjectState) -> np.ndarray:
        """The object's position for guidance: C' averaged over this and the last end of
        step (the tilts move C from side to side). C is where the robots hold it, so the
        commanded C is used, free of the estimator's noise (1.5 m above G, 0.3 deg of attitude
        noise would put 8 mm on an estimated C)."""
        c = self.traj.eval(st.t)[0][:2]
        if self._prev_c is not None:
            return 0.5 * (c + self._prev_c)
        return c

    def _travel_heading(self) -> float:
        """Heading of travel: the lean heading (fast, smooth) plus a slowly learnt bias
        (TravelTrack). Holding a heading, the point that travels is the contact point G: the
        object walks where G walks. Going to a waypoint or along a circle, the guidance steers
        C' (averaged over two ends of step), so its travel is C''s; at a large nutation C' is
        L sin(theta) from G (1.2 m for large-steel at 55 deg) and every turn of the object about
        G swings it sideways by that much times the turn, more than the walk moves G, so a
        heading held on C' walks off."""
        g = self.heading_ctl.guidance
        track = self._track_c if g is not None and g.mode != "heading" else self._track_g
        return track.heading(self._heading)

    def _contact(self, st: ObjectState) -> np.ndarray:
        """The contact point G of a state (from the configuration when the source left it out)."""
        g = np.asarray(st.G, float)
        if not np.any(g):
            g = points(self.obj, np.asarray(st.q, float))["G"]
        return g.copy()

    def _record_travel(self, st: ObjectState) -> None:
        """At an end of step: the midpoint of G's chord from the last end and C' (averaged over
        two ends) with this step's lean heading, into the travel tracks."""
        g = self._contact(st)[:2]
        if self._g_end is not None and math.isfinite(self._heading):
            self._track_g.add(0.5 * (g + self._g_end), self._heading)
            self._track_c.add(self._gpos[-1], self._heading)
        self._g_end = g

    def _heading_error(self) -> float:
        """Commanded heading minus the heading of travel (heading mode: the commanded heading;
        waypoint and circle: the guidance's desired heading)."""
        g = self.heading_ctl.guidance
        if g is None or self._desired is None:
            return 0.0
        ref = g.heading if g.mode == "heading" else self._desired
        return wrap(ref - self._travel_heading())

    def _walk_direction(self, gy: float, gx: float) -> tuple[float, float]:
        """The WALK tilt direction (along y_g, along x_g) at phi < 0.

        A tilt does two things: its y_g part turns the object about G by about
        u_y / (L sin theta), and the alternating turns are what make the zigzag of G advance
        (forward per step ~ stride * turn / 2); its component along the pumping gradient
        g = (g_y, g_x) injects energy. The steady tilt must only make up the loss,
        E_loss = loss_guess * E_d, so with a tilt of size `tilt_budget` the direction may lean
        away from g by up to w = acos(E_loss / (|g| tilt_budget)). The y_g part of the tilt that
        just makes up the loss, E_loss cos(a) / (|g| cos(a - a_g)), grows toward the edge, so
        the direction is the edge a_g +- w with the larger |cos a| (checked by simulation: for
        large-steel at 20 deg this gives ~1.2 cm per step against 0.77 along y_g)."""
        cfg = self.cfg
        if cfg.tilt_angle is not None:
            a = math.radians(cfg.tilt_angle)
            return math.cos(a), math.sin(a)
        if cfg.tilt_mode == "y_g":
            return math.copysign(1.0, gy), 0.0
        gnorm = math.hypot(gy, gx)
        a_g = math.atan2(gx, gy)
        need = cfg.loss_guess * self.e_desired / (gnorm * cfg.tilt_budget)
        if need >= 1.0:
            return gy / gnorm, gx / gnorm
        w = math.acos(need)
        # the y_g part of the tilt that makes up the loss, u_y = E_loss cos(a) / pump(a),
        # grows as the direction leans away from g: take the edge of the budget (|a - a_g| = w)
        # on the side with the larger |cos a|
        a = max((a_g - w, a_g + w), key=lambda x: abs(math.cos(x)))
        return math.cos(a), math.sin(a)

    def _steer_sign(self) -> int:
        """Which side's tilts to lessen for a positive heading error. A tilt turns the object
        about G by its y_g part over L sin(theta) (at a large nutation that is nearly all a
        tilt does to the object's pose, Sec. V-A2), counter-clockwise for a move along +y_g;
        the WALK tilt at an extreme of side s moves C by -s dy along y_g, so lessening side s
        turns the object by s dy: counter-clockwise (a positive heading error) for s = sign(dy).
        Large-steel at 55 deg pumps with dy < 0 (against the paper's small-nutation tilts), and
        steering with the small-nutation sign turned it the wrong way."""
        dy = self.walk_direction[0]
        return self.cfg.steer_sign * (1 if dy >= 0 else -1)

    def _half_period(self) -> float:
        """The measured duration of a step (median over the last six), inf before two."""
        ts = [s.t for s in self.steps[-7:]]
        if len(ts) < 3:
            return math.inf
        return float(np.median(np.diff(ts)))

    def _gy_at(self, amplitude: float) -> float:
        """The model's pumping gradient along y_g (J/m) at the spin amplitude (rad)."""
        a = math.degrees(abs(amplitude))
        return min(self._grad_table, key=lambda r: abs(r[0] - a))[1]

    def _direction_for(self, amplitude: float) -> tuple[float, float]:
        """Unit tilt direction (along y_g, along x_g) for the spin amplitude (rad), from the
        model's pumping gradients tabulated over amplitudes (nearest entry)."""
        a = math.degrees(amplitude)
        best = min(self._dir_table, key=lambda r: abs(r[0] - a))
        return best[1], best[2]

    def _tilt(self, t: float, st: ObjectState, side: int, u: float,
              along_yg: bool = False) -> None:
        """Tilt C by u along y_g, away from the equilibrium (at an extreme of sign `side`, +y_g
        injects energy when side < 0), time-scaled inside the wrench cone at G."""
        if abs(u) < 1e-6:
            return
        xg, yg = tilt_frame(st.psi)
        if along_yg:
            dy, dx = 1.0, 0.0
        elif self._phase == "STOP":
            dy, dx = math.copysign(1.0, self._gy_at(st.phi)), 0.0
        elif self._phase == "WALK":
            dy, dx = self.walk_direction
        else:
            dy, dx = self._direction_for(abs(st.phi))
        direction = -side * dy * yg + dx * xg
        lim = lateral_limits(self.obj, np.asarray(st.q, float), self.cfg.friction)
        a_max = min(lim.symmetric, self.cfg.a_max_robot)
        if self.cfg.c_accel_max > 0:
            a_max = min(a_max, self.cfg.c_accel_max)
        t_min = min(self.cfg.tilt_time, 0.4 * self._half_period())
        dur = min_jerk_duration(u, a_max, self.cfg.v_max, t_min)
        self._add_move(Move(t, dur, u * direction, kind="tilt"))

    def _on_middle(self, ev: StepEvent, st: ObjectState) -> None:
        t = ev.t
        # psi at phi = 0 differs between the two swing directions: average the last two
        self._middle_headings = (self._middle_headings + [heading_of(st.psi)])[-2:]
        hs = self._middle_headings
        self._heading = math.atan2(sum(math.sin(h) for h in hs), sum(math.cos(h) for h in hs))
        if self._phase in ("SWING_UP", "WALK", "STOP"):
            # a correction must be over well before the next extreme
            dur = min(self.cfg.nutation_time, 0.35 * self._half_period())
            self._nutation_move(t, st, self.theta_d, dur, gain=self.cfg.nutation_gain)
        if self._phase == "STOP" and abs(self._last_extreme) < math.radians(
                self.cfg.stop_amplitude):
            self._start_raise(t)

    def _advance(self, st: ObjectState) -> None:
        t = st.t
        phase = self._phase
        if phase == "TIP_FORWARD":
            if t >= self._tip_done_at and not self.traj.busy(t):
                self._set_phase("SWING_UP", t)
                self.energy.set_setpoint(self.e_desired, reset_integral=True)
                self._kick_side = -1 if st.phi >= 0 else 1
                self._kick_t = t
                self._tilt(t, st, self._kick_side, self.cfg.kick, along_yg=True)  # the kick
        elif phase == "SWING_UP":
            if not self.steps and t - self._kick_t > 2.0:
                # the kick left the object below the detection threshold: kick again
                self._kick_t = t
                self._kick_side = -self._kick_side
                self._tilt(t, st, self._kick_side, self.cfg.kick, along_yg=True)
            elif self._swingup_stalled():
                # the tilts cannot pump more: walk at the amplitude reached
                reached = self.steps[-1].energy
                amp = abs(self.steps[-1].extreme)
                a = math.degrees(amp)
                why = (f"swing-up stalled at E = {reached:.4g} J of {self.e_desired:.4g} J "
                       f"({a:.1f} deg of {self.cfg.amplitude:g}): amplitude setpoint lowered")
                self.reasons.append(why)
                self.stall = {"t": t, "energy": reached, "energy_desired": self.e_desired,
                              "amplitude_deg": a, "reason": why}
                self.events.append({"t": t, "kind": "stall", "step": self.steps[-1].step,
                                    "energy": reached, "energy_desired": self.e_desired,
                                    "amplitude_deg": a})
                self.e_desired = reached
                self.energy.set_setpoint(reached)
                _, gy, gx = min(self._grad_table, key=lambda r: abs(r[0] - a))
                self.walk_direction = self._walk_direction(gy, gx)
                self.heading_ctl.sign = self._steer_sign()
                self._enter_walk(st)
            elif self.steps and self.steps[-1].energy >= (1 - self.cfg.swingup_tolerance) * \
                    self.e_desired:
                self._enter_walk(st)

        elif phase == "WALK":
            if self.heading_ctl.reached or (self._target_steps is not None
                                            and self.walk_steps >= self._target_steps):
                self._set_phase("STOP", t)
        elif phase == "STOP":
            # the rocking may also have died out below the event detection: no end of step
            # for 3 s and the spin small
            last_end = self.steps[-1].t if self.steps else self._phase_since
            if (t - max(last_end, self._phase_since) > 3.0 and abs(st.phi) < math.radians(
                    self.cfg.stop_amplitude) and not self.traj.busy(t)):
                self._start_raise(t)
        elif phase == "RAISE":
            if not self.traj.busy(t):
                self._set_phase("IDLE", t)

    def _swingup_stalled(self) -> bool:
        """Twenty steps of the swing-up without 2 % energy gain over the ten before."""
        sw = [s for s in self.steps if s.phase == "SWING_UP"]
        if len(sw) < 30:
            return False
        a = np.mean([s.energy for s in sw[-20:-10]])
        b = np.mean([s.energy for s in sw[-10:]])
        return bool(b < 1.02 * a)

    def _enter_walk(self, st: ObjectState) -> None:
        """Into WALK; without a guidance yet, hold the heading of travel from here. The tilts
        change direction, so the energy controller restarts from the model's pumping gain
        along the WALK direction (its identification takes over from there)."""
        from planner.pumping import pumping_gain_along

        self._set_phase("WALK", st.t)
        amp = min(self.cfg.amplitude, max(3.0, math.degrees(abs(self.steps[-1].extreme))
                                          if self.steps else self.cfg.amplitude))
        k = pumping_gain_along(self.obj, self.cfg.nutation, round(amp, 1), self.cfg.tilt_time,
                               tuple(round(v, 4) for v in self.walk_direction),
                               du=0.5 * self.cfg.tilt_budget)
        if k > 0:
            self.energy.restart(k, self.cfg.loss_guess * self.e_desired)
        pending, self._pending = self._pending, None
        if pending is not None:
            pos = self._guidance_position(st)
            h = self._travel_heading() if math.isfinite(self._heading) else self._lean_heading()
            if pending[0] == "heading":
                self.heading_ctl.set(Guidance("heading", heading=pending[1],
                                              origin=(float(pos[0]), float(pos[1]))))
            else:
                r, d = pending[1], pending[2]
                centre = (pos[0] - d * r * math.sin(h), pos[1] + d * r * math.cos(h))
                self.heading_ctl.set(Guidance("circle", target=centre, radius=r, direction=d))
        elif self.heading_ctl.guidance is None:
            # hold the heading the object walks off in, once eight WALK steps show it (the
            # WALK tilts may send it another way than the swing-up did)
            self._hold_after = self.walk_steps + 8


class TravelTrack:
    """The direction in which one point of the object travels, as the lean heading (the
    heading of x_g at the middles of the steps: fast and smooth) plus a bias learnt at `rate`
    per step: the mean difference between the direction the point moved over the last
    TRAVEL_WINDOW steps and the mean lean heading over the same steps. Steering lessens one
    side's tilts, which also changes the zigzag, so the lean direction alone would mislead the
    guidance; the displacement alone reacts to every steer at once and makes the loop chatter.
    `backward`: the point moves against the lean (some presets do, depending on the tilt
    direction that pumps); then the heading is the lean turned by 180 deg (plus the bias)."""

    def __init__(self, rate: float, window: int = TRAVEL_WINDOW) -> None:
        self.rate = rate
        self.window = window
        self.bias = 0.0
        self.backward = False
        self._decided = False
        self._contrary = 0
        self._pos: list[np.ndarray] = []
        self._lean: list[float] = []

    def add(self, pos: np.ndarray, lean: float) -> None:
        """One end of step: where the point is and the lean heading (rad); learns the bias
        once a window of steps is in and the point's walk over it stands out of its scatter."""
        self._pos = (self._pos + [np.asarray(pos, float)[:2].copy()])[-(self.window + 1):]
        self._lean = (self._lean + [float(lean)])[-(self.window + 1):]
        d = self.displacement()
        if d is None:
            return
        hs = self._lean[-self.window:]
        lean_w = math.atan2(sum(math.sin(h) for h in hs), sum(math.cos(h) for h in hs))
        # the first clear reading decides backward; after that it flips only when a whole
        # window of readings in a row is clearly the other way (a fast turn of the object
        # swings G's track around for a few steps; flipping on it turns the steering about)
        along = float(d[0] * math.cos(lean_w) + d[1] * math.sin(lean_w)) / math.hypot(*d)
        clear = None if abs(along) < 0.5 else along < 0.0
        if clear is not None:
            if self._decided and clear != self.backward:
                self._contrary += 1
                if self._contrary >= self.window:
                    self.backward, self._contrary = clear, 0
            else:
                self.backward, self._decided, self._contrary = clear, True, 0
        if clear is None or clear != self.backward:
            return  # the bias learns from readings along the current direction of travel only
        meas = wrap(math.atan2(d[1], d[0]) - lean_w - (math.pi if self.backward else 0.0))
        self.bias = wrap(self.bias + self.rate * wrap(meas - self.bias))

    def displacement(self) -> np.ndarray | None:
        """The point's displacement over the last window of steps: the slope of a straight-line
        fit through its positions times the window. None before a window, when it is under
        5 mm, or when it does not stand out of the fit's scatter (slope under SIGNIFICANCE
        standard errors): the walk of G is a few mm a step, and the positions it is measured
        from wobble by as much with the amplitude and the estimate's noise."""
        if len(self._pos) <= self.window:
            return None
        p = np.array(self._pos)
        k = np.arange(len(p), dtype=float)
        k -= k.mean()
        sxx = float(k @ k)
        v = (k @ (p - p.mean(axis=0))) / sxx
        res = p - p.mean(axis=0) - np.outer(k, v)
        sigma = math.sqrt(float(np.sum(res * res)) / max(len(p) - 2, 1) / 2.0)
        d = v * self.window
        speed = math.hypot(v[0], v[1])
        if math.hypot(d[0], d[1]) <= 5e-3 or speed <= SIGNIFICANCE * sigma / math.sqrt(sxx):
            return None
        return d

    def heading(self, lean: float) -> float:
        """The heading of travel (rad) for the lean heading now."""
        return wrap(lean + (math.pi if self.backward else 0.0) + self.bias)


def heading_error(desired: float, heading: float) -> float:
    """desired - heading, wrapped (rad)."""
    return wrap(desired - heading)
