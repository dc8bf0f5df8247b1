"""Where a deployment starts: the team of its setting, C at rest, the object's configuration,
and each robot's start position (the allocation of the rest C target). Shared by the sim world,
the sim robots and the planner so they agree without talking.
"""

from __future__ import annotations

import numpy as np

from services.config import ConfigError, Deployment


def team(dep: Deployment):
    """The planner.allocation Team of the deployment's setting; robot services must match it."""
    from planner.allocation import team_for_setting

    obj = dep.load_object()
    try:
        t = team_for_setting(dep.deployment.setting, obj, dep.nutation, **dep.deployment.team)
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{dep.path}: deployment.setting/team: {e}") from None
    ids = [r.id for r in t.robots]
    configured = [s.robot_id for s in dep.robots()]
    if configured and sorted(configured) != sorted(ids):
        raise ConfigError(f"{dep.path}: the robot services have robot_id {configured} but the "
                          f"team of '{dep.deployment.setting}' is {ids}")
    return t


def c_start(dep: Deployment) -> np.ndarray:
    """C at the start: above the origin with the object upright (the gait's upright nutation),
    where the gait's tip-forward begins."""
    obj = dep.load_object()
    return np.array([0.0, 0.0, obj.height_for_nutation(dep.upright)])


def q_start(dep: Deployment) -> np.ndarray:
    """The object at rest (phi = 0, psi = 0) with C at c_start."""
    from dynamics.kinematics import configuration

    obj = dep.load_object()
    return configuration(obj, c_start(dep), dep.upright)


def rest_force(dep: Deployment) -> np.ndarray:
    """The force the robots apply at C with the object at rest at q_start."""
    from dynamics import dae
    from planner.allocation import force_at_c

    obj = dep.load_object()
    q = q_start(dep)
    c = c_start(dep)
    y = np.concatenate([q, np.zeros(5)])
    ref = np.array([c[0], c[1], 0.0, 0.0, 0.0, 0.0])
    _, lam = dae.accelerations(y, np.array(obj.params), ref, np.zeros(3), 0.0, 0.0)
    return np.asarray(force_at_c(obj, q, np.zeros(5), lam), float)


def initial_robot_positions(dep: Deployment) -> dict[str, list[float]]:
    """Each robot's start position: the allocation of C at rest."""
    from planner.allocation import allocate, heading_from_psi
    from planner.gait import CSample

    t = team(dep)
    c = c_start(dep)
    sample = CSample(t=0.0, position=c, velocity=np.zeros(3), acceleration=np.zeros(3))
    targets = allocate(t, sample, rest_force(dep), heading_from_psi(float(q_start(dep)[2])))
    return {tg.id: [float(v) for v in tg.position] for tg in targets}
