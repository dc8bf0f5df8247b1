"""The real MAVSDK (4.x, native) against the PX4 emulator on 127.0.0.1: everything the px4 robot
type relies on, plus the refusals PX4 gives."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import (
    OffboardAsync,
    OffboardError,
    OffboardResult,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

pytestmark = pytest.mark.timeout(90)


async def connect(port: int) -> tuple[Any, Any, dict[str, Any]]:
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await sdk.first_autopilot(10.0)
    if system is None:
        sdk.destroy()
        pytest.fail("MAVSDK did not discover the emulated autopilot")
    plugins = {"action": ActionAsync(system), "telemetry": TelemetryAsync(system),
               "offboard": OffboardAsync(system), "param": ParamAsync(system)}
    return sdk, system, plugins


async def first(gen: Any, cond: Any = lambda v: True, timeout: float = 10.0) -> Any:
    async def run() -> Any:
        async for v in gen:
            if cond(v):
                return v
    return await asyncio.wait_for(run(), timeout)


def test_full_flight_through_mavsdk(make_emulator, arun) -> None:
    emu = make_emulator(position=(2.0, -1.0, 0.0))

    async def main() -> None:
        sdk, system, pl = await connect(emu.client[1])
        tel, act, off, par = pl["telemetry"], pl["action"], pl["offboard"], pl["param"]
        try:
            assert await system.is_connected()
            health = await first(tel.subscribe_health(), lambda h: h.is_armable)
            assert health.is_local_position_ok and health.is_global_position_ok
            assert health.is_home_position_ok and health.is_gyrometer_calibration_ok
            # parameters: set and read back, int (bytewise) and float
            await par.set_param_int("EKF2_EV_CTRL", 11)
            assert await par.get_param_int("EKF2_EV_CTRL") == 11
            await par.set_param_float("COM_OF_LOSS_T", 0.5)
            assert await par.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.5)
            assert emu.params["EKF2_EV_CTRL"] == 11 and emu.params["COM_OF_LOSS_T"] == 0.5
            # world (2, -1, 0) is NED (-1, 2, 0)
            pv = await first(tel.subscribe_position_velocity_ned())
            assert (pv.position.north_m, pv.position.east_m) == pytest.approx((-1.0, 2.0))
            await act.set_takeoff_altitude(1.5)
            await act.arm()
            assert await first(tel.subscribe_armed(), lambda a: a, 3.0)
            await act.takeoff()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 3.0)
            await first(tel.subscribe_position_velocity_ned(),
                        lambda p: p.position.down_m < -1.4 and abs(p.velocity.down_m_s) < 0.2)
            assert await first(tel.subscribe_in_air(), lambda a: a, 3.0)
            # offboard: stream first (MAVSDK re-sends at 20 Hz), then switch
            tgt = PositionNedYaw(0.0, 2.5, -2.0, 90.0)
            await off.set_position_velocity_ned(tgt, VelocityNedYaw(0, 0, 0, 90.0))
            await asyncio.sleep(0.3)
            await off.start()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3.0)
            n0 = emu.counters["setpoints"]
            t0 = time.monotonic()
            p = await first(tel.subscribe_position_velocity_ned(),
                            lambda p: math.dist((p.position.north_m, p.position.east_m,
                                                 p.position.down_m), (0.0, 2.5, -2.0)) < 0.05,
                            15.0)
            rate = (emu.counters["setpoints"] - n0) / (time.monotonic() - t0)
            assert rate > 15  # MAVSDK's own re-sending keeps the stream alive
            assert np.allclose(emu.snapshot()["position"], [2.5, 0.0, 2.0], atol=0.06)
            assert abs(p.velocity.north_m_s) < 0.3
            # attitude telemetry: heading 90 deg in NED = facing east = world yaw 0
            e = await first(tel.subscribe_attitude_euler(), lambda e: abs(e.yaw_deg - 90) < 2)
            assert abs(e.roll_deg) < 3 and abs(e.pitch_deg) < 3
            bat = await first(tel.subscribe_battery())
            assert 90 < bat.remaining_percent <= 100 and 14 < bat.voltage_v < 17
            act_out = await first(tel.subscribe_actuator_output_status())
            assert np.mean(act_out.actuator[:4]) == pytest.approx(0.20, abs=0.02)
            # land and disarm: PX4 disarms by itself COM_DISARM_LAND after touchdown
            await act.land()
            await first(tel.subscribe_landed_state(),
                        lambda s: s == LandedState.ON_GROUND, 15.0)
            assert await first(tel.subscribe_armed(), lambda a: not a, 5.0) is False
            assert emu.snapshot()["position"][2] == pytest.approx(0.0, abs=1e-6)
        finally:
            sdk.destroy()

    arun(main(), 80)


def test_refusals_through_mavsdk(make_emulator, arun) -> None:
    emu = make_emulator(gps=False, px4_params={"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3})

    async def main() -> None:
        sdk, _system, pl = await connect(emu.client[1])
        tel, act, off = pl["telemetry"], pl["action"], pl["offboard"]
        try:
            h = await first(tel.subscribe_health())
            await asyncio.sleep(0.6)
            h = await first(tel.subscribe_health())
            assert not h.is_armable and not h.is_local_position_ok  # no vision: no estimate
            with pytest.raises(ActionError) as ei:
                await act.arm()
            assert ei.value.result in (ActionResult.BUSY, ActionResult.COMMAND_DENIED)
            assert not emu.snapshot()["armed"]
            assert any("Arming denied" in s for s in emu.statustexts)
            with pytest.raises(ActionError):
                await act.takeoff()  # no position estimate: no takeoff
            # offboard start with no setpoint: refused (MAVSDK checks it before PX4 could)
            with pytest.raises(OffboardError) as eo:
                await off.start()
            assert eo.value.result == OffboardResult.NO_SETPOINT_SET
            assert emu.snapshot()["mode"] == "AUTO.LOITER"
        finally:
            sdk.destroy()

    arun(main(), 60)


def test_connecting_to_nothing_times_out(arun) -> None:
    # a port nobody sends to: MAVSDK finds no autopilot and says so (None), quickly
    async def probe() -> None:
        import socket

        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            t0 = time.monotonic()
            assert await sdk.first_autopilot(1.0) is None
            assert time.monotonic() - t0 < 3.0
        finally:
            sdk.destroy()

    arun(probe(), 10)
