"""The PX4 emulator at the MAVLink level (pymavlink over UDP on 127.0.0.1): heartbeat and PX4
modes, the parameter protocol with the bytewise int encoding, COMMAND_ACK refusals, the offboard
entry rule and the offboard-loss failsafe (hold, then land) when the setpoint stream stops."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from firmware_bridge.frames import world_to_ned
from sim.px4_emulator.emulator import MODES
from sim.px4_emulator.multirotor import Load
from sim.px4_emulator.params import INT32, REAL32, int_to_wire, wire_to_int

pytestmark = pytest.mark.timeout(60)


def custom(mode: str) -> int:
    main, sub = MODES[mode]
    return main << 16 | sub << 24


def set_param(c, name: str, value: float | int, ptype: int) -> object:
    t = time.monotonic()
    wire = int_to_wire(int(value)) if ptype == INT32 else float(value)
    c.mav.param_set_send(1, 1, name.encode(), wire, ptype)
    return c.wait("PARAM_VALUE", lambda m: m.param_id == name, 2.0, since=t)


def test_heartbeat_identifies_a_px4_quadrotor(make_emulator, raw_client) -> None:
    emu = make_emulator(sysid=3)
    c = raw_client(emu.client[1])
    c.target = 3
    hb = c.wait("HEARTBEAT")
    assert hb.get_srcSystem() == 3 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == custom("AUTO.LOITER") == 0x3040000
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    # the streams MAVSDK needs are there
    for m in ("SYS_STATUS", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
              "EXTENDED_SYS_STATE", "BATTERY_STATUS"):
        c.wait(m, timeout=3.0)
    # an unknown command gets a real answer, not silence
    assert c.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_UNSUPPORTED


def test_parameter_protocol_with_bytewise_ints(make_emulator, raw_client) -> None:
    emu = make_emulator()
    c = raw_client(emu.client[1])
    c.wait("HEARTBEAT")
    t = time.monotonic()
    c.mav.param_request_list_send(1, 1)
    first = c.wait("PARAM_VALUE", since=t)
    n = first.param_count
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        with c.lock:
            got = {m.param_index: m for tt, m in c.msgs
                   if tt >= t and m.get_type() == "PARAM_VALUE"}
        if len(got) == n:
            break
        time.sleep(0.02)
    assert len(got) == n == len(emu.params) and sorted(got) == list(range(n))
    # read by name: an int32 comes bytewise (small ints are denormal floats on the wire)
    t = time.monotonic()
    c.mav.param_request_read_send(1, 1, b"SYS_AUTOSTART", -1)
    pv = c.wait("PARAM_VALUE", lambda m: m.param_id == "SYS_AUTOSTART", since=t)
    assert pv.param_type == INT32 and wire_to_int(pv.param_value) == 4001
    assert pv.param_value != 4001.0  # not the C-cast encoding
    # set int and float, echoed, and stored
    pv = set_param(c, "EKF2_EV_CTRL", 11, INT32)
    assert wire_to_int(pv.param_value) == 11 and emu.params["EKF2_EV_CTRL"] == 11
    pv = set_param(c, "COM_OF_LOSS_T", 0.7, REAL32)
    assert pv.param_type == REAL32 and pv.param_value == pytest.approx(0.7)
    # a float written to an int parameter is refused: the echo carries the unchanged value
    pv = set_param(c, "EKF2_EV_CTRL", 3.0, REAL32)
    assert wire_to_int(pv.param_value) == 11 and emu.params["EKF2_EV_CTRL"] == 11


def test_arming_checks_and_vision_input(make_emulator, raw_client) -> None:
    emu = make_emulator(gps=False)  # indoors: the position estimate needs vision
    c = raw_client(emu.client[1])
    c.wait("HEARTBEAT")
    t = time.monotonic()
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == \
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    c.wait("STATUSTEXT", lambda m: "Arming denied" in m.text, since=t)
    st = c.wait("SYS_STATUS", since=time.monotonic())
    assert not st.onboard_control_sensors_health & 0x10000000  # prearm check failing
    set_param(c, "EKF2_EV_CTRL", 11, INT32)
    set_param(c, "EKF2_HGT_REF", 3, INT32)
    stop = threading.Event()

    def vision() -> None:  # the mocap, in NED through the one conversion function
        while not stop.is_set():
            s = emu.snapshot()
            n, e, d = world_to_ned(s["position"])
            c.mav.vision_position_estimate_send(int(s["t"] * 1e6), n, e, d, 0, 0,
                                                math.pi / 2)
            time.sleep(1 / 40)

    th = threading.Thread(target=vision, daemon=True)
    th.start()
    try:
        c.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & 0x10000000, 3.0,
               since=time.monotonic())
        time.sleep(1.1)
        assert 25 <= emu.vision_rate() <= 45
        assert emu.vision_error_max_m < 1e-3 and emu.vision_yaw_error_max < 1e-6
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 2.0)
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
        # an injected sensor fault makes the arming check fail again
        emu.set_prearm_failure("Gyro 0 inconsistent")
        t = time.monotonic()
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == \
            mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        c.wait("STATUSTEXT", lambda m: "Gyro 0" in m.text, since=t)
    finally:
        stop.set()
        th.join()


def test_offboard_entry_rule_and_loss_failsafe(make_emulator, raw_client) -> None:
    emu = make_emulator()
    c = raw_client(emu.client[1])
    c.wait("HEARTBEAT")
    set_param(c, "COM_OF_LOSS_T", 0.5, REAL32)
    set_param(c, "COM_FAIL_ACT_T", 1.0, REAL32)
    set_param(c, "COM_OBL_RC_ACT", 4, INT32)
    set_param(c, "MIS_TAKEOFF_ALT", 1.5, REAL32)
    R = mavlink
    assert c.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
    assert c.command(R.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == R.MAV_RESULT_ACCEPTED
    c.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.4, 10.0)
    # disarming in the air is refused
    assert c.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 0) == R.MAV_RESULT_TEMPORARILY_REJECTED
    # offboard without a setpoint stream: refused, the mode stays
    t = time.monotonic()
    assert c.command(R.MAV_CMD_DO_SET_MODE, 129, 6, 0) == R.MAV_RESULT_TEMPORARILY_REJECTED
    c.wait("STATUSTEXT", lambda m: "Offboard" in m.text, since=t)
    assert emu.snapshot()["mode"] != "OFFBOARD"
    # stream position setpoints (type_mask 0x9f8: position + yaw) at 20 Hz, then switch
    streaming = threading.Event()
    streaming.set()
    target_ned = (1.0, 0.5, -1.5)

    def stream() -> None:
        while streaming.is_set():
            c.mav.set_position_target_local_ned_send(0, 1, 1, R.MAV_FRAME_LOCAL_NED, 0x9F8,
                                                     *target_ned, 0, 0, 0, 0, 0, 0, 0.0, 0.0)
            time.sleep(0.05)

    th = threading.Thread(target=stream, daemon=True)
    th.start()
    try:
        time.sleep(0.3)
        assert c.command(R.MAV_CMD_DO_SET_MODE, 129, 6, 0) == R.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: m.custom_mode == custom("OFFBOARD"), 2.0)
        c.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), target_ned) < 0.1,
               12.0)
        # world frame: north 1, east 0.5, down -1.5 is x=0.5, y=1, z=1.5
        assert np.allclose(emu.snapshot()["position"], [0.5, 1.0, 1.5], atol=0.1)
    finally:
        streaming.clear()
        th.join()
    t_stop = time.monotonic()
    hold = c.wait("HEARTBEAT", lambda m: m.custom_mode == custom("AUTO.LOITER"), 2.0,
                  since=t_stop)
    assert hold.system_status == R.MAV_STATE_CRITICAL
    c.wait("STATUSTEXT", lambda m: "offboard signal lost" in m.text, since=t_stop)
    # hold for COM_FAIL_ACT_T, then the COM_OBL_RC_ACT action: land
    c.wait("HEARTBEAT", lambda m: m.custom_mode == custom("AUTO.LAND"), 3.0, since=t_stop)
    t_land = emu.snapshot()["t"]
    assert 1.2 < t_land - t_stop < 2.5
    assert emu.counters["failsafes"] == 1
    c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == R.MAV_LANDED_STATE_ON_GROUND, 8.0,
           since=t_stop + 1.0)
    # auto-disarm COM_DISARM_LAND after touchdown
    c.wait("HEARTBEAT", lambda m: not m.base_mode & R.MAV_MODE_FLAG_SAFETY_ARMED, 4.0,
           since=t_stop + 1.0)
    assert emu.snapshot()["position"][2] == pytest.approx(0.0, abs=1e-6)


def test_world_force_hook_loads_the_vehicle(make_emulator, raw_client) -> None:
    """A world coupled in lockstep: a body hanging on a cable pulls the hovering vehicle down;
    PX4's integrator holds the altitude and the thrust rises by force / F_max."""
    emu = make_emulator(px4_params={"MIS_TAKEOFF_ALT": 1.5})
    c = raw_client(emu.client[1])
    c.wait("HEARTBEAT")
    R = mavlink
    assert c.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
    assert c.command(R.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == R.MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == custom("AUTO.LOITER"), 10.0,
           since=time.monotonic() + 0.5)
    anchor, length, load = np.zeros(3), 1.2, 0.45  # 0.45 kg hanging on a 1.2 m cable
    calls = []

    def cable(t: float, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        calls.append(t)
        d = p - anchor
        if np.linalg.norm(d) < length:
            return np.zeros(3)  # slack: the body rests on the ground
        return np.array([0.0, 0.0, -load * 9.80665])  # taut and lifted: its weight

    emu.set_force_hook(cable)
    t_hook = time.monotonic()
    dip = []
    for _ in range(120):  # PX4's velocity integrator (MPC_Z_VEL_I_ACC 2) takes seconds
        time.sleep(0.1)
        dip.append(emu.snapshot()["position"][2])
    s = emu.snapshot()
    assert 1.0 < min(dip) < 1.45  # the load pulled it down first
    assert s["position"][2] == pytest.approx(1.5, abs=0.04)  # then the integrator took it
    m = emu.model.p
    expected = 100 * (m.mass + load) * 9.80665 / m.max_thrust_n
    assert s["thrust_pct"] == pytest.approx(expected, abs=0.5) and 25 < expected < 27
    out = c.wait("ACTUATOR_OUTPUT_STATUS", since=time.monotonic())
    assert 100 * np.mean(out.actuator[:4]) == pytest.approx(expected, abs=0.7)
    n_calls, elapsed = len(calls), time.monotonic() - t_hook
    assert 200 < n_calls / elapsed < 300  # called at the physics rate (250 Hz)
    # a broken world is ignored and counted, the vehicle keeps flying
    emu.set_force_hook(lambda t, p, v: np.array([math.nan, 0.0, 0.0]))
    time.sleep(0.3)
    assert emu.counters["bad_forces"] > 10
    assert emu.snapshot()["position"][2] == pytest.approx(1.5, abs=0.05)
    # a held object's load (a force and its effective mass) reaches the vehicle's step: the
    # load it feels is the force less the added mass times its own acceleration
    added = np.diag([0.15, 0.1, 0.0])
    emu.set_force_hook(lambda t, p, v: Load(np.array([0.4, 0.0, 0.0]), added))
    time.sleep(0.2)
    s = emu.snapshot()
    assert np.allclose(emu.model.m_ext, added)
    assert np.allclose(s["load_n"], [0.4, 0, 0] - added @ s["acceleration"], atol=1e-9)
    bad = emu.counters["bad_forces"]
    emu.set_force_hook(lambda t, p, v: Load(np.zeros(3), np.eye(2)))  # malformed: dropped
    time.sleep(0.2)
    assert emu.counters["bad_forces"] > bad + 10


def test_a_stall_of_the_emulator_does_not_age_its_vision(make_emulator, raw_client) -> None:
    """In SITL the world that feeds the mocap and the emulator share a process: starved of CPU,
    both stop together. The emulator's own stall does not count against the vision timeout
    (lockstep SITL stops PX4's clock with the world's); vision lost while it runs does."""
    emu = make_emulator(gps=False, px4_params={"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3,
                                               "MIS_TAKEOFF_ALT": 1.0})
    c = raw_client(emu.client[1])
    c.wait("HEARTBEAT")
    feeding = threading.Event()
    feeding.set()
    stop = threading.Event()

    def vision() -> None:
        while not stop.is_set():
            if feeding.is_set():
                s = emu.snapshot()
                n, e, d = world_to_ned(s["position"])
                c.mav.vision_position_estimate_send(int(s["t"] * 1e6), n, e, d, 0, 0, 0)
            time.sleep(1 / 50)

    th = threading.Thread(target=vision, daemon=True)
    th.start()
    R = mavlink
    try:
        c.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & 0x10000000, 3.0,
               since=time.monotonic())
        assert c.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
        assert c.command(R.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == R.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m: m.custom_mode == custom("AUTO.LOITER"), 10.0,
               since=time.monotonic() + 0.5)
        # the host stalls the emulator and the mocap's source together for 1.5 s
        feeding.clear()
        with emu._lock:  # noqa: SLF001 - its loop kept from running, as a starved thread
            time.sleep(1.5)
        feeding.set()
        time.sleep(1.0)
        assert emu.stalled_s > 1.3
        assert emu.counters["failsafes"] == 0 and emu.snapshot()["mode"] == "AUTO.LOITER"
        # the vision lost for 1.5 s while the emulator runs: the position failsafe lands it
        t = time.monotonic()
        feeding.clear()
        c.wait("STATUSTEXT", lambda m: "no local position" in m.text, 2.5, since=t)
        assert emu.snapshot()["mode"] == "AUTO.LAND" and emu.counters["failsafes"] == 1
    finally:
        stop.set()
        th.join()
