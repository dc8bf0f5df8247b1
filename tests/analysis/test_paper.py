"""The paper's experiments as rows: each row's deployment is its setting's field file with only
what defines the experiment changed, and it loads as a deployment; the figures of a report
come out in the paper's units, and their ratio is withheld from a run that does not count."""

from __future__ import annotations

import math

import pytest
import tomli_w

from analysis.paper import BY_NAME, FIG9C, ROWS, ours, pick, ratios, row_deployment
from planner.allocation import team_for_setting
from services.config import load_deployment
from services.sitl import field_file, load_toml


def _flatten(d: dict, pre: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _flatten(v, f"{pre}{k}.")
        else:
            out[f"{pre}{k}"] = v
    return out


@pytest.mark.parametrize("row", ROWS, ids=[r.name for r in ROWS])
def test_a_rows_deployment_is_its_field_file_with_the_experiment_changed(tmp_path, row):
    field = load_toml(field_file(row.setting), "deployment file")
    dep = row_deployment(field, row)
    changed = {k for k, v in _flatten(dep).items() if _flatten(field).get(k, object()) != v}
    allowed = {"deployment.name", "deployment.object", "gait.nutation", "gait.amplitude",
               "deployment.team.angle_deg"} | {
        f"services.{n}.params.backend.{k}" for n, keys in row.backends.items() for k in keys
    } | {f"gait.{k}" for k in row.gait}
    assert changed <= allowed, changed - allowed
    assert set(_flatten(field)) <= set(_flatten(dep))  # nothing of the field file dropped
    p = tmp_path / "experiment.toml"
    p.write_text(tomli_w.dumps(dep))
    d = load_deployment(p)
    g = d.gait_config()
    assert (g.nutation, g.amplitude) == (row.nutation_deg, row.amplitude_deg)
    assert d.deployment.setting == row.setting and d.deployment.object == row.object
    if row.angle_deg is not None:  # the team the planner builds has the paper's V
        from dynamics.object import PRESETS

        team = team_for_setting(row.setting, PRESETS[row.object], math.radians(row.nutation_deg),
                                **d.deployment.team)
        assert team.angle_deg == pytest.approx(row.angle_deg)
    assert field == load_toml(field_file(row.setting), "deployment file")  # not edited


def test_the_rows_carry_the_papers_figures():
    # Fig. 9(c) large-steel, Fig. 12(e), Fig. 13(c) as printed in Sec. VII
    assert BY_NAME["fig9c-20"].paper["forward_per_step_cm"] == FIG9C[("large-steel", 20.0)][0]
    assert BY_NAME["fig12e-obtuse"].angle_deg == 159.0 and \
        BY_NAME["fig12e-obtuse"].nutation_deg == 29.8
    assert BY_NAME["fig12e-acute"].paper["amplitude_deg"] == 39.2
    assert BY_NAME["fig13c-120"].paper["thrust_pct"] == 26.9
    # the paper's net distance is its steps times its stride (to its rounding)
    for r in ROWS:
        p = r.paper
        assert p["net_forward_m"] == pytest.approx(p["steps"] * p["forward_per_step_cm"] / 100,
                                                   rel=0.12), r.name


def test_pick_keeps_the_tables_order_and_names_the_known_rows():
    assert [r.name for r in pick(["fig13c-90", "fig9c-20"])] == ["fig9c-20", "fig13c-90"]
    assert len(pick(None)) == len(ROWS)
    with pytest.raises(ValueError, match="unknown row.*fig9c-20"):
        pick(["fig9c-21"])


def test_a_row_of_another_setting_is_refused():
    field = load_toml(field_file("dual-quad-cable"), "deployment file")
    with pytest.raises(ValueError, match="single-arm-caging experiment"):
        row_deployment(field, BY_NAME["fig9c-20"])


def test_a_reports_figures_and_their_ratio_to_the_papers():
    rep = {"forward_per_step_m": 0.0102, "amplitude_deg_mean": 33.8, "amplitude_deg_std": 0.4,
           "steps": 80, "net_forward_m": 0.82,
           "robots": {"quad0": {"thrust_pct_mean": 27.0}, "quad1": {"thrust_pct_mean": 28.5}}}
    mine = ours(rep)
    assert mine["forward_per_step_cm"] == pytest.approx(1.02)
    assert mine["thrust_pct"] == 28.5  # the busier vehicle
    paper = BY_NAME["fig13c-120"].paper
    q = ratios(paper, mine)
    assert q["forward_per_step_cm"] == pytest.approx(1.02 / 2.05)
    assert q["amplitude_deg"] == pytest.approx(33.8 / 34.0)
    assert q["thrust_pct"] == pytest.approx(28.5 / 26.9)
    assert "steps" not in q  # depends on how long a run walks
    assert all(v is None for v in ratios(paper, mine, counts=False).values())
    arm = ours({"forward_per_step_m": 0.01, "robots": {"arm0": {"rejected": 0}}})
    assert arm["thrust_pct"] is None and "thrust_pct" not in ratios(BY_NAME["fig9c-20"].paper,
                                                                    arm)


def _walking_c(obj, nutation_deg: float, upright_deg: float):
    """C while walking in the world (the start C above the origin, the tip-forward rolling
    the object about its fixed contact point) and the static force and points there in the
    frame of `static_force` (C above the origin)."""
    import numpy as np

    from planner.allocation import static_force

    F, C, G = static_force(obj, math.radians(nutation_deg))
    _, _, g_up = static_force(obj, math.radians(upright_deg))
    shift = np.array([0.0, abs(G[1]) - abs(g_up[1]), 0.0])
    return C + shift, shift, F, C, G


ARM_ROWS = [r.name for r in ROWS if "-arm-" in r.setting]


@pytest.mark.parametrize("name", ARM_ROWS)
def test_each_arm_base_stands_where_its_arm_walks_the_single_arms_path(tmp_path, name):
    # the single arm's base was placed for its C path while walking (tests/services/
    # test_sitl_ur.py checks the joint speeds along it); every arm of a row stands at the same
    # offset from its C (caging) or its anchor (cables, the V translating with C) while walking
    from dynamics.object import PRESETS
    from planner.allocation import solve

    single = load_deployment(field_file("single-arm-caging"))
    (arm,) = single.robots()
    g = single.gait_config()
    c_single = _walking_c(PRESETS[single.deployment.object], g.nutation, g.upright)[0]
    offset = [b - c for b, c in zip(arm.params.backend["base_position"], c_single, strict=True)]
    row = BY_NAME[name]
    p = tmp_path / "experiment.toml"
    p.write_text(tomli_w.dumps(row_deployment(load_toml(field_file(row.setting), "x"), row)))
    dep = load_deployment(p)
    gr = dep.gait_config()
    obj = PRESETS[row.object]
    c_walk, shift, F, C, G = _walking_c(obj, gr.nutation, gr.upright)
    if row.setting.endswith("caging"):
        points = [c_walk]
    else:
        team = team_for_setting(row.setting, obj, math.radians(gr.nutation),
                                **dep.deployment.team)
        points = list(solve(team, C, F, math.radians(gr.heading), G)[0] + shift)
    for svc, point in zip(dep.robots(), points, strict=True):
        rel = [b - a for b, a in zip(svc.params.backend["base_position"], point, strict=True)]
        assert rel == pytest.approx(offset, abs=0.005), (svc.robot_id, rel, offset)


def test_the_dual_arm_field_file_stands_its_bases_by_the_same_rule():
    # the rule the rows follow is the one the dual-arm field file was built by
    from dynamics.object import PRESETS
    from planner.allocation import solve

    single = load_deployment(field_file("single-arm-caging"))
    (arm,) = single.robots()
    g = single.gait_config()
    obj = PRESETS[single.deployment.object]
    offset = [b - c for b, c in zip(arm.params.backend["base_position"],
                                    _walking_c(obj, g.nutation, g.upright)[0], strict=True)]
    dep = load_deployment(field_file("dual-arm-cable"))
    gd = dep.gait_config()
    _, shift, F, C, G = _walking_c(obj, gd.nutation, gd.upright)
    team = team_for_setting("dual-arm-cable", obj, math.radians(gd.nutation),
                            **dep.deployment.team)
    anchors = solve(team, C, F, math.radians(gd.heading), G)[0] + shift
    for svc, a in zip(dep.robots(), anchors, strict=True):
        rel = [b - x for b, x in zip(svc.params.backend["base_position"], a, strict=True)]
        assert rel == pytest.approx(offset, abs=0.005)
