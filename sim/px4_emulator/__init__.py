"""PX4 emulator: a MAVLink endpoint with PX4's commander behaviour over a multirotor model."""

from sim.px4_emulator.emulator import MODES, Px4Emulator
from sim.px4_emulator.fleet import Px4Fleet
from sim.px4_emulator.multirotor import Multirotor, MultirotorParams, PositionTarget

__all__ = ["MODES", "Multirotor", "MultirotorParams", "PositionTarget", "Px4Emulator", "Px4Fleet"]
