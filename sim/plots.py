"""Plots of a closed-loop run (Fig. 9): the path of G, E, theta and phi over time, and the
forward displacement per step."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def write_plots(sim, res, out_dir: Path) -> list[str]:
    """Write path.png, time.png and steps.png into out_dir; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(res.g[:, 0], res.g[:, 1], lw=0.6, label="G (contact point)")
    ax.plot(res.c[:, 0], res.c[:, 1], lw=0.8, label="C' (control point)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{sim.obj.name}: path of G (Fig. 9a)")
    ax.legend()
    f = out_dir / "path.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    files.append(str(f))

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axs[0].plot(res.t, res.energy_osc, lw=0.7)
    axs[0].axhline(sim.gait.e_desired, ls="--", c="k", lw=0.6)
    axs[0].set_ylabel("E_osc (J)")
    axs[1].plot(res.t, np.degrees(res.y[:, 3]), lw=0.7)
    axs[1].set_ylabel("theta (deg)")
    axs[2].plot(res.t, np.degrees(res.y[:, 4]), lw=0.5)
    axs[2].set_ylabel("phi (deg)")
    axs[2].set_xlabel("t (s)")
    axs[0].set_title("energy, nutation and spin (Fig. 9b)")
    f = out_dir / "time.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    files.append(str(f))

    walk = [s for s in sim.gait.steps if s.phase == "WALK"]
    fig, ax = plt.subplots(figsize=(8, 3))
    if len(walk) > 1:
        d = []
        for a, b in zip(walk[:-1], walk[1:], strict=False):
            h = sim._desired_heading_at(a)
            db = sim._true_c(res, b.t) - sim._true_c(res, a.t)
            d.append(float(db @ np.array([math.cos(h), math.sin(h)])))
        ax.plot(np.arange(1, len(d) + 1), np.array(d) * 100, lw=0.7)
    ax.set_xlabel("step")
    ax.set_ylabel("forward per step (cm)")
    f = out_dir / "steps.png"
    fig.tight_layout()
    fig.savefig(f, dpi=120)
    plt.close(fig)
    files.append(str(f))
    return files
