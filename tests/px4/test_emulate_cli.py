"""`rockwalk emulate px4` as its own process, flown by the real MAVSDK like PX4 SITL instances."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

pytestmark = pytest.mark.timeout(60)


def _free_pair() -> int:
    import socket

    for _ in range(50):
        s1 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s1.bind(("127.0.0.1", 0))
        port = s1.getsockname()[1]
        s2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s2.bind(("127.0.0.1", port + 1))
        except OSError:
            continue
        finally:
            s1.close()
            s2.close()
        return port
    raise RuntimeError("no two consecutive free UDP ports")


def test_two_standalone_vehicles_flown_by_mavsdk(arun) -> None:
    port = _free_pair()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "emulate", "px4", "--port", str(port), "--count", "2",
         "--sysid", "5", "--duration", "14", "--param", "MIS_TAKEOFF_ALT=1.0", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    async def fly() -> float:
        sdks = []
        try:
            systems = []
            for i in range(2):
                sdk = Mavsdk(Configuration.create_with_component_type(
                    ComponentType.GROUND_STATION))
                sdks.append(sdk)
                await sdk.add_any_connection(f"udpin://127.0.0.1:{port + i}")
                system = await sdk.first_autopilot(10.0)
                assert system is not None
                assert await system.get_system_id() == 5 + i
                systems.append(system)
            par = ParamAsync(systems[1])
            assert await par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(1.0)
            act, tel = ActionAsync(systems[1]), TelemetryAsync(systems[1])
            await act.arm()
            await act.takeoff()
            t0 = time.monotonic()
            async for pv in tel.subscribe_position_velocity_ned():
                if pv.position.down_m < -0.9 or time.monotonic() - t0 > 8:
                    return -pv.position.down_m
            return 0.0
        finally:
            for sdk in sdks:
                sdk.destroy()

    try:
        alt = arun(fly(), 30)
        out, err = proc.communicate(timeout=25)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert alt > 0.9
    assert proc.returncode == 0, err
    res = json.loads(out)
    v1, v2 = res["vehicles"]
    assert (v1["sysid"], v2["sysid"]) == (5, 6) and v2["client_port"] == port + 1
    assert not v1["armed"] and v1["position"][2] == 0.0  # left alone on the ground
    assert v2["armed"] and v2["position"][2] == pytest.approx(1.0, abs=0.1)  # still hovering
    assert v2["position"][0] == pytest.approx(2.0)  # parked 2 m from the first
    assert v2["thrust_pct"] == pytest.approx(20.0, abs=1.0)
    assert v2["commands"] >= 2 and v1["rx_messages"] > 0
