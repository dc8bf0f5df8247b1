"""RTDE wire format (protocol version 2) as the UR controller speaks it on port 30004.

A packet is `>HB` (size including the 3-byte header, type) + payload, big-endian. The types we
serve: 'V' protocol version, 'v' controller version, 'O'/'I' output/input recipe setup, 'S'
start, 'P' pause, 'U' data package, 'M' text message. Variable names and types follow UR's RTDE
guide; an unknown name is answered 'NOT_FOUND' like the real controller does.
"""

from __future__ import annotations

import re
import struct
from typing import Any

HEADER = struct.Struct(">HB")

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

# struct format of each RTDE type
TYPE_FORMATS: dict[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

_OUTPUTS: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D",
    "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "actual_current_window": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D",
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
    "ft_raw_wrench": "VECTOR6D",
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "time_scale_source": "UINT32",
    "actual_tool_speed": "VECTOR6D",
}

_INPUTS: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}

_REGISTER = re.compile(r"^(input|output)_(bit|int|double)_register_(\d+)$")
_REG_TYPES = {"bit": "BOOL", "int": "INT32", "double": "DOUBLE"}


def variable_type(name: str, direction: str) -> str:
    """The RTDE type of variable `name` for 'output' or 'input' recipes, or 'NOT_FOUND'."""
    m = _REGISTER.match(name)
    if m:
        io, kind, idx = m.group(1), m.group(2), int(m.group(3))
        lo, hi = (64, 127) if kind == "bit" else (0, 47)
        if not lo <= idx <= hi:
            return "NOT_FOUND"
        if direction == "input" and io != "input":
            return "NOT_FOUND"
        return _REG_TYPES[kind]
    if direction == "output":
        return _OUTPUTS.get(name, "NOT_FOUND")
    return _INPUTS.get(name, "NOT_FOUND")


class Recipe:
    """One output or input recipe: names, types and a precompiled struct."""

    def __init__(self, recipe_id: int, names: list[str], types: list[str]) -> None:
        self.recipe_id = recipe_id
        self.names = names
        self.types = types
        self.valid = "NOT_FOUND" not in types and "IN_USE" not in types
        self.is_vector = [t.startswith("VECTOR") for t in types]
        self.struct = (
            struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types)) if self.valid else None
        )

    def pack(self, values: dict[str, Any]) -> bytes:
        """A 'U' packet with this recipe's variables taken from `values`."""
        assert self.struct is not None
        flat: list[Any] = [self.recipe_id]
        for n, t in zip(self.names, self.types, strict=True):
            v = values[n]
            if t.startswith("VECTOR"):
                flat.extend(v)
            else:
                flat.append(v)
        body = self.struct.pack(*flat)
        return HEADER.pack(len(body) + 3, DATA_PACKAGE) + body

    def pack_values(self, values: list[Any]) -> bytes:
        """A 'U' packet from values in recipe order (vectors as sequences)."""
        assert self.struct is not None
        flat: list[Any] = [self.recipe_id]
        for v, vec in zip(values, self.is_vector, strict=True):
            if vec:
                flat.extend(v)
            else:
                flat.append(v)
        body = self.struct.pack(*flat)
        return HEADER.pack(len(body) + 3, DATA_PACKAGE) + body

    def unpack(self, payload: bytes) -> dict[str, Any]:
        """Values of an input 'U' payload (recipe id byte included)."""
        assert self.struct is not None
        flat = self.struct.unpack(payload)
        out: dict[str, Any] = {}
        i = 1
        for n, t in zip(self.names, self.types, strict=True):
            size = {"VECTOR3D": 3, "VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6}.get(t, 1)
            out[n] = flat[i] if size == 1 else list(flat[i : i + size])
            i += size
        return out


def packet(ptype: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(len(payload) + 3, ptype) + payload


def text_message(msg: str, source: str = "ur_emulator", level: int = 1) -> bytes:
    """'M' text message (protocol 2: length-prefixed message and source, warning level)."""
    m, s = msg.encode()[:255], source.encode()[:255]
    return packet(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))
