"""The Foxglove layouts in docker/foxglove/ are the ones analysis/foxglove_layout.py builds, and
every message path in them names a topic the live server and the log carry and a field of
that topic's schema, with the robots of the setting's field file."""

from __future__ import annotations

import json
import re
from pathlib import Path

import msgspec
import pytest

from analysis.foxglove_layout import layout_json, write_layouts
from planner.settings import SETTINGS
from services.config import load_deployment
from services.messages import type_for_key
from services.sitl import field_file
from services.viz import LIVE_KEYS, SCENE_TOPIC, TF_TOPIC

REPO = Path(__file__).resolve().parents[2] / "docker" / "foxglove"
PATH = re.compile(r'^"([^"]+)"((?:\.[A-Za-z_]+(?:\[\d+\])?)*)$')


def _strings(node, keys=("value", "topicPath")):
    if isinstance(node, dict):
        for k, v in node.items():
            if k in keys and isinstance(v, str):
                yield v
            else:
                yield from _strings(v, keys)
    elif isinstance(node, list):
        for v in node:
            yield from _strings(v, keys)


def _served(key: str) -> bool:
    from services.messages import _match

    return any(_match(p, key) or p == key for p in LIVE_KEYS)


def test_the_layout_files_are_current(tmp_path):
    for p in write_layouts(tmp_path):
        assert (REPO / p.name).read_text() == p.read_text(), (
            f"regenerate: python -m analysis.foxglove_layout docker/foxglove ({p.name})")


@pytest.mark.parametrize("setting", SETTINGS)
def test_every_path_names_a_served_topic_and_a_field_of_its_schema(setting):
    doc = json.loads(layout_json(setting))
    text = json.dumps(doc)
    assert SCENE_TOPIC in text and TF_TOPIC in text
    paths = list(_strings(doc))
    assert len(paths) >= 6
    robots = {s.robot_id: s.robot_type for s in load_deployment(field_file(setting)).robots()}
    seen_robots = set()
    for p in paths:
        m = PATH.match(p)
        assert m, f"{setting}: '{p}' is not a quoted topic with fields"
        key, fields = m.group(1), [f for f in m.group(2).split(".") if f]
        assert _served(key), f"{setting}: {key} is not served live"
        t = type_for_key(key)
        assert t is not None, key
        if "/robot/" in key:
            seen_robots.add(key.split("/")[3])
        if fields:
            name = fields[0].split("[")[0]
            names = {f.encode_name for f in msgspec.structs.fields(t)}
            assert name in names, f"{setting}: {t.__name__} has no field {name} ({p})"
    assert seen_robots == set(robots), (seen_robots, robots)
    flies = any(t == "px4" for t in robots.values())
    assert any(p.endswith(".thrust_pct") for p in paths) == flies
