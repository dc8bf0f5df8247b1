"""The planner never runs a gait on robots that are down: the real PlannerService (its setup on
a real bus, its robot-state handler and its tick) aborts the moment a flying robot lands,
disarms or says not ok while the gait moves, says why in the gait's reasons and events, and
refuses to start while a robot is silent or down. Which robots fly is the backend's
capability, not a type name."""

from __future__ import annotations

import threading
import time

import pytest

from dynamics.kinematics import points
from firmware_bridge.robot import robot_class
from services.bus import Bus, BusConfig, open_session
from services.config import load_deployment
from services.layout import q_start
from services.messages import Keys, ObjectStateMsg, RobotStateMsg
from services.planner import PlannerService, robot_down

DEPLOYMENT = """
[deployment]
name = "test-dual-quad"
setting = "dual-quad-cable"
object = "large-steel"
[bus]
router = "{router}"
[gait]
nutation = 55.0
amplitude = 34.0
upright = 50.0
[services.planner]
kind = "planner"
params = {{ stale_s = 2.0, flight = {{ pretension_s = 0.2 }} }}
[services.robot-quad0]
kind = "robot"
robot_type = "px4"
robot_id = "quad0"
params = {{ backend = {{ connection = "udpin://127.0.0.1:14540" }} }}
[services.robot-quad1]
kind = "robot"
robot_type = "px4"
robot_id = "quad1"
params = {{ backend = {{ connection = "udpin://127.0.0.1:14541" }} }}
"""


def _state(rid: str, *, ok: bool = True, armed: bool = True, in_air: bool = True,
           mode: str = "OFFBOARD") -> RobotStateMsg:
    return RobotStateMsg(t_meas=time.monotonic(), robot_id=rid, position=[0.0, 0.0, 2.5],
                         velocity=[0.0] * 3, ok=ok, armed=armed, in_air=in_air, mode=mode,
                         thrust_pct=27.0)


@pytest.fixture
def planner(tmp_path, router):
    cfg = tmp_path / "deployment.toml"
    cfg.write_text(DEPLOYMENT.format(router=router))
    dep = load_deployment(cfg)
    svc = PlannerService(dep, dep.service("planner"))
    svc.bus = Bus(open_session(BusConfig(mode="client", connect=[router])), "planner")
    svc.setup()
    svc.feed = lambda: _feed(svc, dep)
    svc.feed()  # the first state makes the gait (seconds on a loaded machine: then it is stale)
    svc.feed()  # a fresh one, as the estimator's next sample would be
    assert svc.gait is not None and svc.gait.phase == "IDLE"
    yield svc
    svc.bus.close()


def _feed(svc, dep) -> None:
    """One fresh object state at rest at the start, handled as the service's loop would."""
    obj = dep.load_object()
    q = q_start(dep)
    P = points(obj, q)
    svc.handle(Keys.OBJECT_STATE, ObjectStateMsg(
        t_meas=time.monotonic(), q=q.tolist(), qd=[0.0] * 5, G=P["G"].tolist(),
        D=P["D"].tolist(), C=P["C"].tolist()))


def test_the_flying_capability_is_the_backends() -> None:
    assert robot_class("px4").flies and not robot_class("sim").flies
    assert not robot_class("ur").flies


def test_what_down_means() -> None:
    assert robot_down(_state("q"), flies=True) is None
    assert robot_down(_state("q", in_air=False), flies=True) == "landed"
    assert robot_down(_state("q", armed=False, in_air=False), flies=True) == "disarmed"
    assert robot_down(_state("q", ok=False, mode="LAND"), flies=True) == "not ok (LAND)"
    # an arm's state has no vehicle fields (armed / in_air default False): not down
    arm = RobotStateMsg(t_meas=0.0, robot_id="arm0", position=[0.0] * 3, velocity=[0.0] * 3)
    assert robot_down(arm, flies=False) is None
    assert robot_down(RobotStateMsg(t_meas=0.0, robot_id="arm0", position=[0.0] * 3,
                                    velocity=[0.0] * 3, ok=False, mode="PROTECTIVE_STOP"),
                      flies=False) == "not ok (PROTECTIVE_STOP)"


def test_a_landed_vehicle_during_walk_aborts_the_gait(planner) -> None:
    svc = planner
    assert svc.flyers == {"quad0", "quad1"}
    # before take-off the vehicles are on the ground: nothing moves, nothing aborts, but the
    # gait will not start on them
    for rid in ("quad0", "quad1"):
        svc._on_robot(Keys.robot_state(rid), _state(rid, armed=False, in_air=False))
    svc.tick(time.monotonic())
    assert svc.gait.phase == "IDLE" and not svc.gait.reasons
    assert "quad0 disarmed" in svc.not_ready() and "quad1 disarmed" in svc.not_ready()
    # in the air: ready; the gait walks
    for rid in ("quad0", "quad1"):
        svc._on_robot(Keys.robot_state(rid), _state(rid))
    assert svc.not_ready() is None
    now = time.monotonic()
    assert svc.gait.command("start", now)["ok"]
    svc.gait._set_phase("WALK", now)  # as after the swing-up (the phase only; the rest real)
    svc.tick(time.monotonic())
    assert svc.gait.phase == "WALK"
    # quad1 touches down (its own failsafe landed it) while its state still says ok
    svc._on_robot(Keys.robot_state("quad1"), _state("quad1", in_air=False, mode="HOLD"))
    svc.tick(time.monotonic())
    assert svc.gait.phase == "ABORT"
    assert svc.gait.reasons == ["robot quad1 landed"]
    assert svc.extra_counters.get("aborts") == 1
    ev = [e for e in svc.gait.events if e.get("kind") == "abort"]
    assert ev and ev[-1]["reason"] == "robot quad1 landed" and ev[-1]["phase"] == "WALK"
    assert svc.gait.status()["reasons"] == ["robot quad1 landed"]


@pytest.mark.parametrize("down, reason", [
    (dict(armed=False, in_air=True), "robot quad0 disarmed"),
    (dict(ok=False, mode="LAND"), "robot quad0 not ok (LAND)"),
])
def test_a_disarmed_or_not_ok_vehicle_aborts_every_moving_phase(planner, down, reason) -> None:
    svc = planner
    for rid in ("quad0", "quad1"):
        svc._on_robot(Keys.robot_state(rid), _state(rid))
    assert svc.gait.command("start", time.monotonic())["ok"]
    assert svc.gait.phase == "TIP_FORWARD"
    svc._on_robot(Keys.robot_state("quad0"), _state("quad0", **down))
    svc.tick(time.monotonic())
    assert svc.gait.phase == "ABORT" and svc.gait.reasons == [reason]


def _start(svc, router) -> dict:
    """`start` as an operator sends it (a query on the planner's queryable), the service
    handling its queue as its loop would."""
    from services.bus import call

    out: dict = {}
    session = open_session(BusConfig(mode="client", connect=[router]))
    th = threading.Thread(target=lambda: out.update(
        call(session, Keys.ctl("planner", "start"), {}, timeout=5.0)))
    th.start()
    try:
        key, msg = svc.queue.get(timeout=5.0)
        svc.handle(key, msg)
        del key, msg  # the answer is complete once the query is dropped
        th.join(5.0)
    finally:
        session.close()
    return out


def test_no_start_before_every_robot_has_reported(planner, router) -> None:
    svc = planner
    assert svc.not_ready() == "no state yet from robot(s) quad0, quad1"
    svc._on_robot(Keys.robot_state("quad0"), _state("quad0"))
    ans = _start(svc, router)
    assert ans == {"ok": False, "error": "no state yet from robot(s) quad1"}
    svc._on_robot(Keys.robot_state("quad1"), _state("quad1", in_air=False))
    assert _start(svc, router)["error"] == "robot(s) down: quad1 landed"
    svc._on_robot(Keys.robot_state("quad1"), _state("quad1"))
    assert svc.not_ready() is None
    ans = _start(svc, router)  # the flight plan pre-tensions first, the gait starts when taut
    assert ans["ok"] and svc.start_pending and svc.gait.phase == "IDLE"


def test_a_vehicle_down_when_the_cables_are_taut_cancels_the_start(planner, router) -> None:
    """start pre-tensions the cables; a vehicle that lands meanwhile: at TAUT the gait does not
    start, the cables are given back and the flight goes on to land."""
    svc = planner
    for rid in ("quad0", "quad1"):
        svc._on_robot(Keys.robot_state(rid), _state(rid))
    assert _start(svc, router)["ok"] and svc.flight.phase == "PRETENSION"
    svc._on_robot(Keys.robot_state("quad0"), _state("quad0", in_air=False))
    time.sleep(0.3)  # the pre-tension (0.2 s) is over
    svc.feed()
    assert svc.gait.phase == "IDLE" and not svc.start_pending
    assert svc.flight.phase == "SLACKEN"
    assert svc.extra_counters.get("start_refused") == 1
