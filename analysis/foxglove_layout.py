"""The Foxglove layouts of the four settings (docker/foxglove/<setting>.json), built with
foxglove-sdk's layout types from each setting's field file, so a layout names the robots the
deployment runs. One layout works on the live server (services/viz.py, `rockwalk sitl
--live`) and on a run's MCAP log: both carry the same topics with the same schemas.

Panels: the 3D scene (`/viz/scene`, `/viz/tf`: the object, C, G and its path, C's target, the
robots and their cables), the object's energy (E and the oscillation energy), its nutation
theta, spin phi and precession psi (q[3], q[4], q[2], rad), the gait phase (and, for flying
robots, the flight phase), the robots' effort (a quadrotor's thrust in %; an arm's joint speeds
are not on the bus, so its attachment point's velocity), and the gait status as it is.

    python -m analysis.foxglove_layout docker/foxglove    # regenerate after a change here
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from services.messages import Keys
from services.viz import SCENE_TOPIC, TF_TOPIC


def topic(key: str) -> str:
    """A bus key as a message path's topic: quoted (the keys have no leading slash)."""
    return json.dumps(key)


def _robots(setting: str) -> list[tuple[str, str]]:
    """(robot id, robot type) of the setting's field deployment."""
    from services.config import load_deployment
    from services.sitl import field_file

    return [(s.robot_id, s.robot_type) for s in load_deployment(field_file(setting)).robots()]


def _plot(title: str, series: list[tuple[str, str]], y_label: str = ""):
    import foxglove.layouts as fl

    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=v, label=label, enabled=True) for v, label in series],
        show_legend=True, legend_display="floating", show_x_axis_labels=True,
        show_y_axis_labels=True, is_synced=True, x_axis_val="timestamp",
        y_axis_label=y_label or None))


def layout(setting: str):
    """The foxglove.layouts.Layout of one setting."""
    import foxglove.layouts as fl

    state = topic(Keys.OBJECT_STATE)
    status = topic(Keys.GAIT_STATUS)
    robots = _robots(setting)
    flies = any(t == "px4" for _, t in robots)
    scene = fl.ThreeDeePanel(title="scene", config=fl.ThreeDeeConfig(
        follow_tf="world", follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=6.0, perspective=True, phi=60.0,
                                            theta_offset=45.0, target=(0.0, 0.0, 0.5)),
        topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                TF_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings(visible=True, frame_id="world",
                                                         size=10.0, divisions=20)}))
    energy = _plot("energy (J)", [(f"{state}.energy", "E"),
                                  (f"{state}.energy_osc", "oscillation")], "J")
    angles = _plot("nutation, spin, precession (rad)", [
        (f"{state}.q[3]", "nutation theta"), (f"{state}.q[4]", "spin phi"),
        (f"{state}.q[2]", "precession psi")], "rad")
    phases = [fl.StateTransitionsSeries(value=f"{status}.phase", label="gait")]
    if flies:
        phases.append(fl.StateTransitionsSeries(value=f"{status}.data.flight.phase",
                                                label="flight"))
    phase = fl.StateTransitionsPanel(title="phase", config=fl.StateTransitionsConfig(
        paths=phases, is_synced=True, show_points=True))
    if flies:
        effort = _plot("thrust (% of max)", [
            (f"{topic(Keys.robot_state(rid))}.thrust_pct", rid) for rid, _ in robots], "%")
    else:
        effort = _plot("attachment velocity (m/s; joint speeds are not on the bus)", [
            (f"{topic(Keys.robot_state(rid))}.velocity[{i}]", f"{rid} v{a}")
            for rid, _ in robots for i, a in enumerate("xyz")], "m/s")
    raw = fl.RawMessagesPanel(title="gait status", config=fl.RawMessagesConfig(
        topic_path=status, expansion="all"))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=energy), fl.SplitItem(content=angles),
        fl.SplitItem(content=phase), fl.SplitItem(content=effort)])
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=1, content=raw)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=left), fl.SplitItem(proportion=2, content=right)]))


def layout_json(setting: str) -> str:
    """The layout file's text: indented JSON."""
    return json.dumps(json.loads(layout(setting).to_json()), indent=1) + "\n"


def write_layouts(folder: Path) -> list[Path]:
    from planner.settings import SETTINGS

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for s in SETTINGS:
        p = folder / f"{s}.json"
        p.write_text(layout_json(s))
        out.append(p)
    return out


if __name__ == "__main__":
    for p in write_layouts(Path(sys.argv[1] if len(sys.argv) > 1 else "docker/foxglove")):
        print(f"wrote {p}")
