"""The four robot settings of the paper (Sec. VII): how many robots hold C and how. One list,
used by the planner, the simulations and every `rockwalk --setting`."""

from __future__ import annotations

CAGING = ("single-arm-caging", "single-quad-caging")
CABLES = ("dual-arm-cable", "dual-quad-cable")
SETTINGS = CAGING + CABLES
DEFAULT_SETTING = "single-arm-caging"
# the largest cable team: robots evenly spaced on a cone of cables, 16 of them ~20 deg apart at
# a 120 deg aperture (the formation's best-tilt search grows with N; larger teams are untested)
MAX_CABLE_ROBOTS = 16
# one line per setting, for help texts
DESCRIPTIONS = {
    "single-arm-caging": "one arm, C in a cage; Fig. 9",
    "single-quad-caging": "one quadrotor, C in a cage under it",
    "dual-arm-cable": "two arms, C on a V of cables; Fig. 12",
    "dual-quad-cable": "two quadrotors, C on a V of cables; Fig. 13",
}
