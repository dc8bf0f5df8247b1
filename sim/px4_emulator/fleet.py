"""Several emulated PX4 vehicles with PX4 SITL's multi-instance convention: vehicle i sends to
client port `client_port + i` with system id `sysid + i`. Used by `rockwalk emulate px4
--count N` and by a SITL world that couples the vehicles to the object (force hooks)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sim.px4_emulator.emulator import Px4Emulator


class Px4Fleet:
    """N Px4Emulator instances; `positions` (world, on the ground) or `spacing` m along x."""

    def __init__(self, n: int, client_port: int = 14540, sysid: int = 1, *,
                 positions: Sequence[Sequence[float]] | None = None,
                 origin: Sequence[float] = (0.0, 0.0), spacing: float = 2.0,
                 **kw: Any) -> None:
        if not 1 <= n <= 16:
            raise ValueError(f"a fleet has 1..16 vehicles, got {n}")
        if sysid + n - 1 > 254 or client_port + n - 1 > 65535:
            raise ValueError("system ids must stay <= 254 and ports <= 65535")
        if positions is not None and len(positions) != n:
            raise ValueError(f"{n} vehicles need {n} positions, got {len(positions)}")
        self.vehicles: list[Px4Emulator] = []
        log = kw.pop("log", None)
        try:
            for i in range(n):
                pos = (np.asarray(positions[i], float) if positions is not None
                       else np.array([origin[0] + i * spacing, origin[1], 0.0]))
                vlog = (lambda m, n=sysid + i: log(f"[px4 {n}] {m}")) if log else None
                self.vehicles.append(Px4Emulator(client_port + i, sysid + i, position=pos,
                                                 log=vlog, **kw))
        except Exception:
            self.stop()
            raise

    def __len__(self) -> int:
        return len(self.vehicles)

    def __getitem__(self, i: int) -> Px4Emulator:
        return self.vehicles[i]

    def connection(self, i: int) -> str:
        """The MAVSDK connection string for vehicle i (a client on this machine)."""
        return f"udpin://127.0.0.1:{self.vehicles[i].client[1]}"

    def start(self) -> Px4Fleet:
        for v in self.vehicles:
            v.start()
        return self

    def stop(self) -> None:
        for v in self.vehicles:
            v.stop()

    def __enter__(self) -> Px4Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def snapshots(self) -> list[dict[str, Any]]:
        return [v.snapshot() for v in self.vehicles]
