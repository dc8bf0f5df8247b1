"""The paper's experiments (Sec. VII) as data: each table row's setting, what defines it (the
object, the nutation, the angle between the cables, the spin amplitude walked) and the figures
the paper measured; and the deployment of a row, made from a setting's field file by changing
only what defines the experiment. Pure: dicts in, dicts out (`rockwalk table --sitl` runs them).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

# the figures of a row, paper and ours alike; RATIO_FIGURES: those compared as ours / paper
# (steps and net distance depend on how long a run walks: shown, not compared)
FIGURES = ("forward_per_step_cm", "amplitude_deg", "amplitude_std_deg", "steps",
           "net_forward_m", "thrust_pct")
RATIO_FIGURES = ("forward_per_step_cm", "amplitude_deg", "thrust_pct")


@dataclass(frozen=True)
class PaperRow:
    """One row of one of the paper's tables: `setting`'s field file with `nutation_deg`,
    `amplitude_deg` (the spin amplitude the paper's gait walked at, the setpoint here),
    `angle_deg` (between the cables) and `object` changed, and where the experiment puts its
    fixed-base robots, `backends` (robot service -> backend keys, e.g. `base_position`);
    `paper`: the paper's figures (FIGURES); `duration_s`: seconds of walking (the paper's
    step count or near it); `note`: where the row departs from the paper's experiment."""

    name: str
    figure: str
    setting: str
    nutation_deg: float
    amplitude_deg: float
    paper: Mapping[str, float]
    angle_deg: float | None = None
    object: str = "large-steel"
    duration_s: float = 150.0
    note: str = ""
    gait: Mapping[str, Any] = field(default_factory=dict)
    backends: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def what(self) -> str:
        """The row in words: object, nutation, cables."""
        s = f"{self.object}, nutation {self.nutation_deg:g} deg"
        return s + (f", cables {self.angle_deg:g} deg apart" if self.angle_deg else "")


def _p(fwd: float, amp: float, std: float, steps: int, net: float,
       thrust: float | None = None) -> dict[str, float]:
    out = {"forward_per_step_cm": fwd, "amplitude_deg": amp, "amplitude_std_deg": std,
           "steps": float(steps), "net_forward_m": net}
    if thrust is not None:
        out["thrust_pct"] = thrust
    return out


# Fig. 9(c): one UR10, torus end-effector, lab floor: (object, nutation deg) -> (net forward
# per step cm, amplitude deg mean, std, steps, net forward m)
FIG9C = {
    ("small-steel", 20.0): (0.67, 39.9, 4.0, 120, 0.80),
    ("medium-steel", 20.0): (0.75, 40.3, 2.1, 120, 0.90),
    ("large-steel", 20.0): (1.07, 39.5, 0.6, 120, 1.28),
    ("large-steel", 25.0): (0.93, 37.7, 0.6, 140, 1.30),
    ("large-steel", 30.0): (0.84, 36.9, 0.6, 160, 1.34),
}

# Where a row's fixed-base arm stands: each base at the offset the single-arm field file's base
# has from its C while walking, from its own C (caging) or anchor (cables) while walking, so
# that the arm sees the path the single arm was placed for (docs/gait.md; checked by
# tests/analysis/test_paper.py). Rows above nutation 20 start leaning at nutation - 10 deg
# (the paper's "initial theta"): the tip-forward then stays as short as the field file's.
ROWS: tuple[PaperRow, ...] = (
    # Fig. 9(c): one UR10, torus end-effector, lab floor
    PaperRow("fig9c-20", "Fig. 9(c)", "single-arm-caging", 20.0, 40.0,
             _p(*FIG9C[("large-steel", 20.0)])),
    PaperRow("fig9c-25", "Fig. 9(c)", "single-arm-caging", 25.0, 40.0,
             _p(*FIG9C[("large-steel", 25.0)]), gait={"upright": 15.0},
             backends={"robot-arm0": {"base_position": [-0.7, 0.311, 0.85]}}),
    PaperRow("fig9c-30", "Fig. 9(c)", "single-arm-caging", 30.0, 40.0,
             _p(*FIG9C[("large-steel", 30.0)]), gait={"upright": 20.0},
             backends={"robot-arm0": {"base_position": [-0.7, 0.302, 0.789]}}),
    # Fig. 11(d): one quadrotor, U-shaped end-effector, lab floor
    PaperRow("fig11d-lab-30", "Fig. 11(d)", "single-quad-caging", 30.0, 40.0,
             _p(1.4, 41.7, 16.6, 100, 1.36), duration_s=120.0,
             note="the paper's object is small-plastic, whose geometry it does not give: "
                  "large-steel here"),
    # Fig. 12(e): two UR10 on a V of two cables, lab floor
    PaperRow("fig12e-acute", "Fig. 12(e)", "dual-arm-cable", 46.4, 40.0,
             _p(0.8, 39.2, 0.6, 120, 0.98), angle_deg=76.8, gait={"upright": 36.4},
             backends={"robot-arm0": {"base_position": [-1.321, -0.279, 1.092]},
                       "robot-arm1": {"base_position": [-0.079, -0.279, 1.092]}}),
    PaperRow("fig12e-obtuse", "Fig. 12(e)", "dual-arm-cable", 29.8, 40.0,
             _p(1.0, 41.2, 1.0, 120, 1.20), angle_deg=159.0, gait={"upright": 19.8},
             backends={"robot-arm0": {"base_position": [-1.683, 0.482, 0.824]},
                       "robot-arm1": {"base_position": [0.283, 0.482, 0.824]}}),
    # Fig. 13(c): two quadrotors on a V of two cables (the paper: large-steel with its add-on mass)
    PaperRow("fig13c-90", "Fig. 13(c)", "dual-quad-cable", 55.0, 34.0,
             _p(1.86, 34.0, 1.7, 123, 2.29, 25.9), angle_deg=90.0,
             note="large-steel (1.8 kg): with the paper's 2.6 kg object (the preset "
                  "large-steel-addon) the field file's 0.25 kg vehicles are pulled down"),
    PaperRow("fig13c-120", "Fig. 13(c)", "dual-quad-cable", 55.0, 34.0,
             _p(2.05, 34.0, 2.8, 123, 2.52, 26.9), angle_deg=120.0,
             note="large-steel (1.8 kg): with the paper's 2.6 kg object (the preset "
                  "large-steel-addon) the field file's 0.25 kg vehicles are pulled down"),
)
BY_NAME = {r.name: r for r in ROWS}


def pick(names: list[str] | None) -> list[PaperRow]:
    """The rows named (all when None or empty), in the table's order; an unknown name is a
    ValueError that lists the known ones."""
    if not names:
        return list(ROWS)
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise ValueError(f"unknown row(s) {', '.join(unknown)}; the rows: "
                         f"{', '.join(BY_NAME)}")
    return [r for r in ROWS if r.name in set(names)]


def row_deployment(field: Mapping[str, Any], row: PaperRow) -> dict[str, Any]:
    """The deployment of `row`: the field file's (as parsed TOML) with the row's object,
    nutation, amplitude, cable angle, gait keys and robot backend keys; every other key as
    the field runs it."""
    dep = field.get("deployment", {})
    if dep.get("setting") != row.setting:
        raise ValueError(f"row {row.name} is a {row.setting} experiment, the deployment is "
                         f"{dep.get('setting')!r}")
    out = copy.deepcopy(dict(field))
    d = out.setdefault("deployment", {})
    d["name"] = f"{d.get('name', row.setting)}-{row.name}"
    d["object"] = row.object
    if row.angle_deg is not None:
        d.setdefault("team", {})["angle_deg"] = row.angle_deg
    g = out.setdefault("gait", {})
    g["nutation"] = row.nutation_deg
    g["amplitude"] = row.amplitude_deg
    g.update(row.gait)
    for name, keys in row.backends.items():
        svc = out.get("services", {}).get(name)
        if svc is None:
            raise ValueError(f"row {row.name} places {name}, which the deployment lacks")
        svc.setdefault("params", {}).setdefault("backend", {}).update(copy.deepcopy(keys))
    return out


def ours(report: Mapping[str, Any]) -> dict[str, float | None]:
    """A SITL report's figures (FIGURES): the contact point's net forward distance per WALK
    step, the spin amplitude, the steps, the net distance, the vehicles' mean thrust."""
    thrust = [float(r["thrust_pct_mean"]) for r in (report.get("robots") or {}).values()
              if isinstance(r, Mapping) and r.get("thrust_pct_mean") is not None]
    return {"forward_per_step_cm": 100.0 * float(report.get("forward_per_step_m") or 0.0),
            "amplitude_deg": float(report.get("amplitude_deg_mean") or 0.0),
            "amplitude_std_deg": float(report.get("amplitude_deg_std") or 0.0),
            "steps": float(report.get("steps") or 0),
            "net_forward_m": float(report.get("net_forward_m") or 0.0),
            "thrust_pct": max(thrust) if thrust else None}


def ratios(paper: Mapping[str, float], mine: Mapping[str, float | None],
           counts: bool = True) -> dict[str, float | None]:
    """ours / paper for each of RATIO_FIGURES the paper has; None for all when the run does
    not count (a run that broke the world's invariants, or did not walk)."""
    out: dict[str, float | None] = {}
    for k in RATIO_FIGURES:
        if k not in paper:
            continue
        p, v = paper[k], mine.get(k)
        out[k] = (v / p) if counts and v is not None and p else None
    return out
