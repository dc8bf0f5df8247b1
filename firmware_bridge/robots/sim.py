"""The `sim` robot: a first-order lag plus a transport latency, no device emulator.

A setpoint (position p_sp, velocity v_sp) takes effect `latency` seconds after it arrives; from
then the commanded point moves as p_cmd(t) = p_sp + v_sp (t - t_sp) and the attachment point
follows it with the first-order lag dp/dt = (p_cmd - p) / tau (the model of sim/closedloop's
robots), or with `feedforward = true` dp/dt = v_sp + (p_cmd - p) / tau; both integrated exactly
for the linear p_cmd. Config: tau, latency, feedforward, initial_position,
and state_file: where the robot's physical position persists across a restart of its service
(a real arm does not jump when its service restarts; without the file it would); fault (SITL
fault injection): "not_ready", a robot that never gets ready (its state says not ok, mode
"not_ready", as an arm held in a protective stop; it refuses setpoints).
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.robot import Robot, RobotError, RobotState, Setpoint, register


@register("sim")
class SimRobot(Robot):
    """First-order-lag robot model with latency; time is the machine's monotonic clock."""

    config_keys = frozenset({"tau", "latency", "feedforward", "initial_position", "state_file",
                             "fault"})

    def __init__(self, robot_id: str, config: dict[str, Any]) -> None:
        super().__init__(robot_id, config)
        self.tau = float(config.get("tau", 0.02))
        self.latency = float(config.get("latency", 0.0))
        self.feedforward = bool(config.get("feedforward", False))
        if not (self.tau > 0 and self.latency >= 0):
            raise ValueError(f"sim robot {robot_id}: need tau > 0 and latency >= 0, got "
                             f"tau={self.tau}, latency={self.latency}")
        self.fault = str(config.get("fault", ""))
        if self.fault not in ("", "not_ready"):
            raise ValueError(f"sim robot {robot_id}: fault must be '' or 'not_ready', got "
                             f"{self.fault!r}")
        self.state_file = Path(config["state_file"]) if config.get("state_file") else None
        p0 = np.asarray(config.get("initial_position", [0.0, 0.0, 0.0]), dtype=float)
        if self.state_file is not None and self.state_file.is_file():
            try:
                p0 = np.asarray(json.loads(self.state_file.read_text())["position"], float)
            except (ValueError, KeyError, OSError):
                pass
        self.p = p0.copy()
        self.v = np.zeros(3)
        self.p_sp = p0.copy()
        self.v_sp = np.zeros(3)
        self.t_sp = time.monotonic()
        self.t = self.t_sp
        self.pending: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self.mode = "idle"
        self._t_saved = 0.0

    def _advance(self, t_to: float) -> None:
        while self.t < t_to:
            t_next = t_to
            if self.pending and self.pending[0][0] < t_next:
                t_next = max(self.pending[0][0], self.t)
            h = t_next - self.t
            if h > 0:
                cmd0 = self.p_sp + self.v_sp * (self.t - self.t_sp)
                cmd1 = self.p_sp + self.v_sp * (t_next - self.t_sp)
                decay = math.exp(-h / self.tau)
                if self.feedforward:
                    p_new = cmd1 + (self.p - cmd0) * decay
                else:  # the lag on a ramp: steady error -v_sp tau
                    lag = self.v_sp * self.tau
                    p_new = cmd1 - lag + (self.p - cmd0 + lag) * decay
                self.p = p_new
                # the instantaneous velocity of the lag at the end of the step
                self.v = (cmd1 - p_new) / self.tau + (self.v_sp if self.feedforward else 0.0)
            self.t = t_next
            while self.pending and self.pending[0][0] <= self.t:
                t_apply, p, v = self.pending.popleft()
                self.p_sp, self.v_sp, self.t_sp = p, v, t_apply
        self._save()

    def _save(self) -> None:
        if self.state_file is None or self.t - self._t_saved < 0.05:
            return
        self._t_saved = self.t
        tmp = self.state_file.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps({"position": self.p.tolist(), "t": self.t}))
            tmp.replace(self.state_file)
        except OSError:  # the run directory went away: the model itself is unaffected
            pass

    async def connect(self) -> None:
        self.mode = "ready"

    async def prepare(self, start: Setpoint) -> None:
        """Placed at the start (a simulated robot needs no motion to get there)."""
        self.limits.check(start)
        self.p = np.asarray(start.position, float).copy()
        self.p_sp = self.p.copy()
        self.v_sp = np.zeros(3)
        self.t = self.t_sp = time.monotonic()
        self.mode = "ready"

    async def send(self, sp: Setpoint) -> None:
        if self.fault == "not_ready":
            raise RobotError(f"sim robot {self.robot_id}: not ready (fault injection)")
        self.limits.check(sp)
        now = time.monotonic()
        self._advance(now)
        self.pending.append((now + self.latency, np.asarray(sp.position, float).copy(),
                             np.asarray(sp.velocity, float).copy()))
        self.mode = "tracking"

    async def hold(self) -> None:
        now = time.monotonic()
        self._advance(now)
        self.pending.clear()
        self.p_sp, self.v_sp, self.t_sp = self.p.copy(), np.zeros(3), now
        self.mode = "hold"

    async def finish(self) -> None:
        await self.hold()
        self.mode = "finished"

    async def state(self) -> RobotState:
        self._advance(time.monotonic())
        # acceleration of the lag, both forms: (v_sp - v) / tau
        acc = (self.v_sp - self.v) / self.tau
        if self.fault == "not_ready":
            return RobotState(t=self.t, position=self.p.copy(), velocity=self.v.copy(),
                              mode="not_ready", ok=False, extras={"acceleration": acc})
        return RobotState(t=self.t, position=self.p.copy(), velocity=self.v.copy(),
                          mode=self.mode, ok=True, extras={"acceleration": acc})

    async def close(self) -> None:
        self._advance(time.monotonic())
        self._t_saved = -1.0
        self._save()
