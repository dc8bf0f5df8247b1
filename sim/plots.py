"""Plots of a closed-loop run (Fig. 9): the paths of G and C' seen from above, E, theta and phi
over time, and the forward displacement per step (of G's swing-pair centroid, dynamics.walk).
Every figure has a title, axis labels with units and a legend for every line, placed outside
the axes so that it hides no data."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dynamics.walk import pair_centroids

LEGEND_OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0,
                  "fontsize": "small"}


def write_plots(sim, res, out_dir: Path) -> list[str]:
    """Write path.png, time.png and steps.png into out_dir; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = sim.gait.cfg
    name = sim.obj.name
    files = []

    def save(fig, f: Path) -> None:
        fig.savefig(f, dpi=120, bbox_inches="tight")
        plt.close(fig)
        files.append(str(f))

    fig, ax = plt.subplots(figsize=(7, 5))
    ax.plot(res.g[:, 0], res.g[:, 1], lw=0.6, label="G, the contact point on the ground")
    ax.plot(res.c[:, 0], res.c[:, 1], lw=0.8, label="C', the control point C seen from above")
    ax.plot(res.g[0, 0], res.g[0, 1], "ko", ms=4, label="start of G")
    ax.plot(res.g[-1, 0], res.g[-1, 1], "ks", ms=4, label="end of G")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{name}: paths seen from above (Fig. 9a)")
    ax.legend(**LEGEND_OUTSIDE)
    save(fig, out_dir / "path.png")

    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    axs[0].plot(res.t, res.energy_osc, lw=0.7, label="E_osc, oscillation energy")
    axs[0].axhline(sim.gait.e_desired, ls="--", c="k", lw=0.6,
                   label=f"E_d, the energy of the {cfg.amplitude:g} deg amplitude")
    axs[0].set_ylabel("energy (J)")
    axs[1].plot(res.t, np.degrees(res.y[:, 3]), lw=0.7, label="theta, nutation")
    axs[1].axhline(cfg.nutation, ls="--", c="k", lw=0.6,
                   label=f"nutation target {cfg.nutation:g} deg")
    axs[1].set_ylabel("nutation (deg)")
    axs[2].plot(res.t, np.degrees(res.y[:, 4]), lw=0.5, label="phi, spin")
    for sgn in (1, -1):
        axs[2].axhline(sgn * cfg.amplitude, ls="--", c="k", lw=0.6,
                       label=f"amplitude setpoint +/-{cfg.amplitude:g} deg" if sgn > 0 else None)
    axs[2].set_ylabel("spin (deg)")
    axs[2].set_xlabel("t (s)")
    for ax in axs:
        ax.legend(**LEGEND_OUTSIDE)
    fig.suptitle(f"{name}: energy, nutation and spin over time (Fig. 9b)", y=0.94)
    save(fig, out_dir / "time.png")

    walk = [s for s in sim.gait.steps if s.phase == "WALK"]
    fig, ax = plt.subplots(figsize=(9, 3.5))
    cents = pair_centroids(res.t, res.g, [s.t for s in walk])
    if len(cents) > 1:  # the swing-pair centroid of G, step to step (dynamics.walk)
        h = res.summary.get("commanded_heading_deg")
        ref = "the commanded heading"
        if h is None:
            h, ref = res.summary.get("travel_heading_deg") or 90.0, "the direction of travel"
        u = np.array([math.cos(math.radians(h)), math.sin(math.radians(h))])
        cm = (np.diff(cents, axis=0) @ u) * 100
        ax.plot(np.arange(1, len(cm) + 1), cm, lw=0.7, marker=".",
                label=f"each step: G's swing-pair centroid along {ref}")
        ax.axhline(float(cm.mean()), ls="--", c="k", lw=0.6,
                   label=f"mean {cm.mean():.2f} cm/step")
        ax.legend(**LEGEND_OUTSIDE)
    else:
        ax.text(0.5, 0.5, "fewer than four walking steps", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel("walking step")
    ax.set_ylabel("forward per step (cm)")
    ax.set_title(f"{name}: forward distance per step (Fig. 9c)")
    save(fig, out_dir / "steps.png")
    return files
