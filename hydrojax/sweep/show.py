"""One design up close: re-run a design of a finished sweep and plot its time histories per scenario."""
from __future__ import annotations

import os

import numpy as np

from .. import optimal as op
from ..conventional import conventional_design
from ..design import Design, paper_design
from ..fileio import pyplot, save_figure, write_marker
from ..simulate import simulate
from .config import variations
from .runner import _scenarios, build_design

__all__ = ["show_design"]


def _design(cfg, design_id):
    if design_id == "paper":
        return paper_design()
    if design_id == "conventional":
        return conventional_design()
    n = cfg.count()
    if not (design_id.startswith("d") and design_id[1:].isdigit() and int(design_id[1:]) < n):
        raise KeyError(f"design {design_id!r} is not in this sweep (d00000 ... d{n - 1:05d}, paper, conventional)")
    i = int(design_id[1:])
    return build_design(cfg, variations(cfg, i, i + 1)[0])


def _optimal(cfg, scenario, design):
    """The DP bound's trajectory on a cycle (stage starts: time, oil fraction, engine power) where the sweep asks
    for it (scenarios.optimal) and the design is a hybrid; else None."""
    if not (getattr(cfg, "optimal", False) and scenario.kind == "cycle" and isinstance(design, Design)):
        return None
    r = op.bound(scenario, [design], keep_path=True, replay=False)
    path, tables = r["path"], r["tables"]
    k = int(round(scenario.duration_s / op.Settings().dt))
    return dict(time_s=np.arange(k) * op.Settings().dt, y=np.asarray(path.y)[0, :k],
                power=np.asarray(tables.power)[0][np.asarray(path.control)[0, :k]], mpg=float(r["mpg_dp"][0]))


def show_design(cfg, design_id: str, out_dir: str) -> list[str]:
    plt = pyplot()
    design = _design(cfg, design_id)
    os.makedirs(out_dir, exist_ok=True)
    write_marker(out_dir, "hydrojax.sweep show")
    files = []
    for name, sc in _scenarios(cfg):
        m, h = simulate(sc, design, dt=cfg.dt, log_every=0.1)
        t = h["time_s"]
        dp = _optimal(cfg, sc, design)
        fig, ax = plt.subplots(2, 2, figsize=(13, 8), sharex=True)
        a = ax[0, 0]
        a.plot(t, h["speed"][0] * 3.6, "k", lw=1, label="speed")
        if sc.kind == "cycle":
            a.plot(np.arange(len(sc.trace)), np.asarray(sc.trace) * 3.6, "0.6", lw=0.8, label="trace")
        a.set_ylabel("speed (km/h)"); a.legend(); a.set_title(f"{design_id} on {name}: speed")
        a = ax[0, 1]
        a.plot(t, 100 * h["soc"][0], "b", lw=1, label="SOC (%)")
        a.plot(t, h["p_acc"][0] / 1e6, "r", lw=0.8, label="HP pressure (MPa)")
        if dp is not None:
            a.plot(dp["time_s"], 100 * dp["y"], "c", lw=1, label="DP bound: oil fraction (%)")
        a.legend(); a.set_title("accumulator" + (" (heuristic against the DP bound)" if dp is not None else ""))
        a = ax[1, 0]
        if dp is not None:
            a.step(dp["time_s"], dp["power"] / 1e3, "m", lw=0.8, where="post",
                   label=f"engine, DP bound ({dp['mpg']:.2f} MPG against {float(m['mpg_raw'][0]):.2f})")
        a.plot(t, h["engine_power"][0] / 1e3, "r", lw=1, label="engine")
        a.plot(t, h["acc_power"][0] / 1e3, "b", lw=0.8, label="into accumulator")
        a.set_ylabel("power (kW)"); a.set_xlabel("time (s)"); a.legend(); a.set_title("power")
        a = ax[1, 1]
        for j, lab in enumerate(("front", "rear")):
            a.plot(t, h["pm_torque"][0][:, j], lw=0.8, label=f"{lab} P/M (per wheel)")
        a.set_ylabel("torque (N m)"); a.set_xlabel("time (s)"); a.legend(); a.set_title("wheel torques")
        fig.tight_layout()
        path = os.path.join(out_dir, f"{name}.png")
        save_figure(fig, path, dpi=100)
        plt.close(fig)
        files.append(path)
    return files
