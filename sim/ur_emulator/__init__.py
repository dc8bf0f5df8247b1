"""UR controller emulator: RTDE (30004), dashboard (29999) and script (30003) servers with the
ur_rtde control-script mailbox executed on an emulated UR10/UR10e."""

from sim.ur_emulator.controller import Snapshot, URControllerEmulator

__all__ = ["Snapshot", "URControllerEmulator"]
