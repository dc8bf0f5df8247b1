"""Object validation: errors name the field and the limit; TOML objects."""

from __future__ import annotations

import pytest

from dynamics.object import PRESETS, ObjectError, ObjectModel, load_object


def test_presets_match_design_table():
    o = PRESETS["moai"]
    assert (o.mass, o.radius, o.apex_height, o.x_cm, o.z_cm) == (4350.0, 0.6, 3.0, 0.7, 1.5)
    assert PRESETS["large-steel"].params[:5] == (1.80, 0.35, 1.5, 0.15, 0.29)


@pytest.mark.parametrize("field,value,msg", [
    ("x_cm", 0.35, "singular"),
    ("mass", 0.0, "'mass' must be > 0"),
    ("radius", -1.0, "'radius' must be > 0"),
    ("apex_height", float("nan"), "'apex_height' must be a finite number"),
    ("z_cm", 2.0, "'z_cm'"),
    ("z_cm", -0.1, "'z_cm' must be > 0"),
    ("x_cm", -0.1, "'x_cm' must be >= 0"),
])
def test_validation_names_the_field(field, value, msg):
    kw = dict(name="t", mass=1.8, radius=0.35, apex_height=1.5, x_cm=0.15, z_cm=0.29)
    kw[field] = value
    with pytest.raises(ObjectError, match=msg):
        ObjectModel(**kw)


def test_toml_object(tmp_path):
    p = tmp_path / "obj.toml"
    p.write_text('name = "crate"\nmass = 20.0\nradius = 0.3\napex_height = 1.2\n'
                 "x_cm = 0.1\nz_cm = 0.4\n")
    o = load_object(str(p))
    assert o.name == "crate" and o.mass == 20.0 and o.apex_height == 1.2


def test_toml_missing_and_unknown_keys(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text("mass = 1.0\nradius = 0.3\n")
    with pytest.raises(ObjectError, match="missing field.*apex_height"):
        load_object(str(p))
    p.write_text("mass = 1.0\nradius = 0.3\napex_height = 1\nx_cm = 0.1\nz_cm = 0.2\ncolour = 3\n")
    with pytest.raises(ObjectError, match="unknown field.*colour"):
        load_object(str(p))
    p.write_text('mass = "heavy"\nradius = 0.3\napex_height = 1\nx_cm = 0.1\nz_cm = 0.2\n')
    with pytest.raises(ObjectError, match="'mass' must be a number"):
        load_object(str(p))
    p.write_text("mass = 1.0\nradius = 0.3\napex_height = 1\nx_cm = 0.3\nz_cm = 0.2\n")
    with pytest.raises(ObjectError, match="singular"):
        load_object(str(p))


def test_unknown_object_lists_presets():
    with pytest.raises(ObjectError, match="large-steel.*moai"):
        load_object("no-such-thing")
    with pytest.raises(ObjectError, match="does not exist"):
        load_object("/nonexistent/x.toml")


def test_the_dual_quad_object_is_large_steel_with_its_add_on_mass_at_the_cm():
    # Sec. VII-E: 2.6 kg; the point-mass model then rocks as large-steel does, and the force
    # the robots hold at C (hence the vehicles' thrust) is 2.6 / 1.8 of large-steel's
    import math

    import numpy as np

    from dynamics.object import PRESETS
    from planner.allocation import static_force

    heavy, base = PRESETS["large-steel-addon"], PRESETS["large-steel"]
    assert heavy.mass == 2.6
    assert (heavy.radius, heavy.apex_height, heavy.x_cm, heavy.z_cm) == (
        base.radius, base.apex_height, base.x_cm, base.z_cm)
    f_heavy, c_heavy, _ = static_force(heavy, math.radians(55.0))
    f_base, c_base, _ = static_force(base, math.radians(55.0))
    np.testing.assert_allclose(c_heavy, c_base, atol=1e-12)
    np.testing.assert_allclose(f_heavy, f_base * 2.6 / 1.8, rtol=1e-9)
