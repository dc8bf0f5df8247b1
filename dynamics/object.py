"""The object model of the paper (Fig. 2): a rigid disk of radius R plus the control point C.

The mass m is concentrated at the centre of mass CM, at (x_CM, 0, z_CM) in the body frame when
the spin phi = 0; C sits at (R, 0, L), above the rim point that touches the ground at phi = 0.
`inertia` is reserved for a distributed-mass model; the point-mass model leaves it None.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

G_EARTH = 9.81


class ObjectError(ValueError):
    """An object definition that cannot be used; the message names the field and the limit."""


@dataclass(frozen=True)
class ObjectModel:
    """Geometry and mass of a cone-shaped object (SI units)."""

    name: str
    mass: float
    radius: float
    apex_height: float
    x_cm: float
    z_cm: float
    g: float = G_EARTH
    inertia: tuple[float, float, float] | None = field(default=None)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def params(self) -> tuple[float, float, float, float, float, float]:
        """(m, R, L, x_CM, z_CM, g): the argument order of the generated code."""
        return (self.mass, self.radius, self.apex_height, self.x_cm, self.z_cm, self.g)

    def height_for_nutation(self, nutation: float) -> float:
        """Height of C that gives the nutation `nutation` (rad) at the equilibrium phi = 0."""
        return self.apex_height * math.cos(nutation)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("inertia")
        return d


def validate(obj: ObjectModel) -> None:
    """Raise ObjectError naming the first field that breaks a limit."""
    for name in ("mass", "radius", "apex_height", "g"):
        v = getattr(obj, name)
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ObjectError(f"{obj.name}: field '{name}' must be a finite number, got {v!r}")
        if v <= 0:
            raise ObjectError(f"{obj.name}: field '{name}' must be > 0, got {v}")
    for name in ("x_cm", "z_cm"):
        v = getattr(obj, name)
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ObjectError(f"{obj.name}: field '{name}' must be a finite number, got {v!r}")
    if obj.x_cm < 0:
        raise ObjectError(f"{obj.name}: field 'x_cm' must be >= 0 (CM toward G), got {obj.x_cm}")
    if abs(obj.x_cm - obj.radius) < 1e-6 * obj.radius:
        raise ObjectError(
            f"{obj.name}: field 'x_cm' = radius = {obj.radius} is singular for the point-mass "
            "model (the CM lies on the axis CG and cannot rock); choose x_cm != radius"
        )
    if obj.z_cm <= 0:
        raise ObjectError(
            f"{obj.name}: field 'z_cm' must be > 0 (CM above the base), got {obj.z_cm}"
        )
    if obj.z_cm >= obj.apex_height:
        raise ObjectError(
            f"{obj.name}: field 'z_cm' = {obj.z_cm} must be below apex_height = {obj.apex_height}"
        )
    if obj.inertia is not None:
        raise ObjectError(
            f"{obj.name}: field 'inertia' is reserved; the point-mass model takes none"
        )


PRESETS: dict[str, ObjectModel] = {
    o.name: o
    for o in (
        ObjectModel("large-steel", 1.80, 0.35, 1.5, 0.15, 0.29),
        # the dual-quad experiment's object (Sec. VII-E): large-steel with an add-on mass, 2.6
        # kg; where the paper fixed the add-on is not given: taken at the CM (the point-mass
        # model's motion is then large-steel's, its forces 2.6 / 1.8 of them)
        ObjectModel("large-steel-addon", 2.60, 0.35, 1.5, 0.15, 0.29),
        ObjectModel("medium-steel", 1.40, 0.225, 1.5, 0.11, 0.36),
        ObjectModel("small-steel", 1.00, 0.15, 1.5, 0.09, 0.40),
        ObjectModel("moai", 4350.0, 0.6, 3.0, 0.7, 1.5),
    )
}

_TOML_KEYS = {"name", "mass", "radius", "apex_height", "x_cm", "z_cm"}


def load_object(spec: str | Path) -> ObjectModel:
    """A preset by name, or a custom object from a TOML file with keys name, mass, radius,
    apex_height, x_cm, z_cm (SI units)."""
    s = str(spec)
    if s in PRESETS:
        return PRESETS[s]
    p = Path(s)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise ObjectError(f"object file '{s}' does not exist")
        if p.is_dir():
            raise ObjectError(f"object file '{s}' is a directory; give a preset name or a "
                              ".toml file")
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ObjectError(f"object file '{s}' is not valid TOML: {e}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise ObjectError(f"object file '{s}' cannot be read: "
                              f"{getattr(e, 'strerror', None) or e}") from None
        data = data.get("object", data)
        missing = sorted(_TOML_KEYS - {"name"} - set(data))
        if missing:
            raise ObjectError(f"object file '{s}': missing field(s) {', '.join(missing)}")
        unknown = sorted(set(data) - _TOML_KEYS)
        if unknown:
            raise ObjectError(
                f"object file '{s}': unknown field(s) {', '.join(unknown)}; "
                f"allowed: {', '.join(sorted(_TOML_KEYS))}"
            )
        vals = {}
        for k in _TOML_KEYS - {"name"}:
            v = data[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ObjectError(f"object file '{s}': field '{k}' must be a number, got {v!r}")
            vals[k] = float(v)
        return ObjectModel(name=str(data.get("name", p.stem)), **vals)
    raise ObjectError(
        f"unknown object '{s}'; presets: {', '.join(PRESETS)} (or a path to a .toml file)"
    )
