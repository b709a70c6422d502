"""Pump/motor and line section of reports/components.md: efficiency maps, reference points, table-vs-analytic error,
line pressure drops.

The functions that compute the numbers are public so that tests and this section use the same code. Everything runs
in float64 (``jax.enable_x64``).
"""
from __future__ import annotations

import os

import jax
import numpy as np

from ..components import line
from ..components import pump_motor as pm
from ..design import loss_table_from_file
from ..fileio import pyplot, save_figure
from ..units import CC, MPA, RPM

__all__ = ["REFERENCE_POINTS", "X_GRID", "RPM_GRID", "DP_GRID_MPA", "reference_points", "efficiency_grid",
           "table_error", "line_drops", "efficiency_figure", "section"]

# SPEC / brief reference: 55 cc/rev, 2000 rpm, 17 MPa, motoring (loss set, x, expected overall efficiency)
REFERENCE_POINTS = (("pourmovahed_uw", 1.0, 0.930), ("pourmovahed_uw", 0.2, 0.694), ("pourmovahed_uw", 0.1, 0.409),
                    ("manufacturer", 1.0, 0.893))
X_GRID = (1.0, 0.75, 0.5, 0.3, 0.2, 0.1)
RPM_GRID = (500.0, 1000.0, 2000.0, 3000.0, 4500.0)
DP_GRID_MPA = (10.0, 17.0, 25.0, 40.0)


def reference_points():
    """Rows (set, x, expected, eta motoring, eta_v, eta_m, eta pumping at -x)."""
    rows = []
    with jax.enable_x64(True):
        for name, x, expected in REFERENCE_POINTS:
            p = pm.pump_motor_params(name)
            e = pm.efficiencies(p, x, 2000.0 * RPM, 17.0 * MPA)
            ep = pm.efficiencies(p, -x, 2000.0 * RPM, 17.0 * MPA)
            rows.append((name, x, expected, float(e.eta), float(e.eta_v), float(e.eta_m), float(ep.eta)))
    return rows


def efficiency_grid(name: str, pumping: bool, x_grid=X_GRID, speed_rpm=RPM_GRID, dp_mpa=17.0,
                    displacement=55.0 * CC) -> np.ndarray:
    """Overall efficiency (0 where not defined), rows x, columns speed, at one pressure. omega > 0; pumping = x < 0."""
    with jax.enable_x64(True):
        p = pm.pump_motor_params(name, displacement=displacement)
        x = np.asarray(x_grid)[:, None] * (-1.0 if pumping else 1.0)
        w = np.asarray(speed_rpm)[None, :] * RPM
        return np.asarray(pm.efficiencies(p, x, w, dp_mpa * MPA).eta)


def table_error(n: int = 20000, seed: int = 0, displacement=55.0 * CC) -> dict:
    """Shipped table (scaled by D/55 cc) vs the analytic model at random off-grid points within the grid."""
    with jax.enable_x64(True):
        pa = pm.pump_motor_params(displacement=displacement)
        pt = pm.pump_motor_params(loss_model="table", table=loss_table_from_file()).replace(displacement=displacement)
        rng = np.random.default_rng(seed)
        x, w = rng.uniform(-1, 1, n), rng.uniform(-6000 * RPM, 6000 * RPM, n)
        dp = rng.uniform(0, 40 * MPA, n)
        oa, ot = pm.evaluate(pa, x, w, dp), pm.evaluate(pt, x, w, dp)
        eq = np.abs(np.asarray(ot.q_loss - oa.q_loss))
        et = np.abs(np.asarray(ot.t_loss - oa.t_loss))
        rel_q = eq / np.abs(np.asarray(oa.q_loss))
        hi, mid = dp >= 10 * MPA, dp >= 2 * MPA
        c = pm.prepare(pa)
        h = pt.table.q_loss.step[2]
        # the efficiency at the reference point through the table
        e_t = float(pm.efficiencies(pt, 1.0, 2000 * RPM, 17 * MPA).eta)
        e_a = float(pm.efficiencies(pa, 1.0, 2000 * RPM, 17 * MPA).eta)
        return dict(displacement=displacement, n=n, q_abs_max=eq.max(), q_bound=float(c.k_st) * np.sqrt(h) / 4.0,
                    q_rel_max_hi=rel_q[hi].max(), q_rel_max_mid=rel_q[mid].max(),
                    t_rel_max=(et / np.abs(np.asarray(oa.t_loss))).max(), eta_ref_table=e_t, eta_ref_analytic=e_a)


def line_drops():
    """Rows per (line, P/M size, speed): flow at x = 1, Re, laminar / Blasius / model drop, power loss."""
    rows = []
    with jax.enable_x64(True):
        for label, lp, disp in (("wheel 19 mm x 2 m", line.LineParams(), 55.0 * CC),
                                ("pump 25.4 mm x 1 m", line.pump_line_params(), 125.0 * CC)):
            d, L, mu = lp.diameter, lp.length, lp.rho * lp.nu
            for rpm in (500.0, 1000.0, 2000.0, 3000.0):
                q = disp * rpm / 60.0
                re = float(line.reynolds(lp, q))
                lam = 128.0 * mu * L * q / (np.pi * d ** 4)
                v = 4.0 * q / (np.pi * d * d)
                turb = 0.316 * re ** -0.25 * (L / d) * lp.rho * v * v / 2.0
                model = float(line.pressure_drop(lp, q))
                rows.append((label, disp / CC, rpm, q, re, lam, turb, model, float(line.power_loss(lp, q))))
    return rows


def efficiency_figure(path: str) -> str:
    """Write overall-efficiency maps (x vs speed at 17 MPa; both sets, motoring and pumping) to ``path`` (PNG)."""
    plt = pyplot()
    xs, rpm = np.linspace(0.02, 1.0, 50), np.linspace(100.0, 4500.0, 45)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True, sharey=True)
    for i, name in enumerate(("pourmovahed_uw", "manufacturer")):
        for j, pumping in enumerate((False, True)):
            eta = efficiency_grid(name, pumping, xs, rpm)
            ax = axes[i, j]
            cs = ax.contourf(rpm, xs, 100 * eta, levels=[0, 20, 40, 60, 70, 80, 85, 90, 92, 94, 96], cmap="viridis")
            ax.set_title(f"{name}, {'pumping' if pumping else 'motoring'}, 17 MPa")
            ax.set_xlabel("speed (rpm)")
            ax.set_ylabel("|x|")
            fig.colorbar(cs, ax=ax, label="overall efficiency (%)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _grid_md(eta, x_grid=X_GRID, speed_rpm=RPM_GRID):
    head = "| x \\ rpm | " + " | ".join(f"{s:.0f}" for s in speed_rpm) + " |"
    sep = "|---" * (len(speed_rpm) + 1) + "|"
    body = [f"| {x:.2f} | " + " | ".join("n/d" if v == 0 else f"{100 * v:.1f}" for v in row) + " |"
            for x, row in zip(x_grid, eta)]
    return [head, sep, *body]


def section(fig_dir: str | None = None) -> str:
    """Markdown for reports/components.md (with ``fig_dir``, also writes pump_motor_efficiency.png there)."""
    L = ["## Pump/motors and lines (SPEC §3.2, §3.4)", "",
         "Loss-based four-quadrant model: `q_hp = x*d*omega + q_loss`, `t_shaft = x*d*dp - sign(omega)*t_loss`; "
         "x*omega > 0 motors, x*omega < 0 pumps. Overall efficiency = shaft power / (q_hp*dp) motoring, "
         "q_hp*dp / shaft power pumping ('n/d' where the output is <= 0). Oil 870 kg/m^3, 32 cSt, 1.7 GPa.", "",
         "### Reference points (55 cc/rev, 2000 rpm, 17 MPa)", "",
         "| loss set | x | expected motoring | motoring eta | eta_v | eta_m | pumping eta (x < 0) |",
         "|---|---|---|---|---|---|---|"]
    for name, x, exp, eta, ev, em, etp in reference_points():
        L.append(f"| {name} | {x:g} | {100 * exp:.1f} % | {100 * eta:.2f} % | {100 * ev:.2f} % | {100 * em:.2f} % | "
                 f"{100 * etp:.2f} % |")
    for name in ("pourmovahed_uw", "manufacturer"):
        for pumping in (False, True):
            L += ["", f"### Overall efficiency (%), {name}, {'pumping' if pumping else 'motoring'}, 55 cc/rev, "
                      f"17 MPa", ""]
            L += _grid_md(efficiency_grid(name, pumping))
    L += ["", "### Pressure dependence (%), pourmovahed_uw, motoring, 2000 rpm", "",
          "| x \\ dp (MPa) | " + " | ".join(f"{v:g}" for v in DP_GRID_MPA) + " |",
          "|---" * (len(DP_GRID_MPA) + 1) + "|"]
    cols = [efficiency_grid("pourmovahed_uw", False, X_GRID, (2000.0,), dp)[:, 0] for dp in DP_GRID_MPA]
    for i, x in enumerate(X_GRID):
        L.append(f"| {x:.2f} | " + " | ".join("n/d" if c[i] == 0 else f"{100 * c[i]:.1f}" for c in cols) + " |")
    if fig_dir is not None:
        efficiency_figure(os.path.join(fig_dir, "pump_motor_efficiency.png"))
        L += ["", "![overall efficiency maps](figures/pump_motor_efficiency.png)"]
    L += ["", "### Loss table vs analytic model (shipped 55 cc/rev table, trilinear, random off-grid points)", "",
          "| D (cc/rev) | points | max abs q_loss error (m^3/s) | bound k_st*sqrt(h)/4 (h = 2 MPa) | "
          "max rel q_loss error, dp >= 10 MPa | max rel q_loss error, dp >= 2 MPa | max rel t_loss error | "
          "eta at reference point, table / analytic |", "|---|---|---|---|---|---|---|---|"]
    for disp in (55.0 * CC, 125.0 * CC):
        e = table_error(displacement=disp)
        L.append(f"| {disp / CC:.0f} | {e['n']} | {e['q_abs_max']:.2e} | {e['q_bound']:.2e} | "
                 f"{100 * e['q_rel_max_hi']:.3f} % | {100 * e['q_rel_max_mid']:.2f} % | {e['t_rel_max']:.1e} | "
                 f"{100 * e['eta_ref_table']:.2f} % / {100 * e['eta_ref_analytic']:.2f} % |")
    L += ["", "At 55 cc/rev only the orifice term ~sqrt(dp) is not multilinear, so the error sits in the first dp "
              "cell (0-2 MPa, where q_loss itself goes to 0 and only the absolute bound means anything). "
              "At 125 cc/rev the table is scaled by D/55 cc: exact for the terms linear in d, but the "
              "orifice term scales as d^(2/3) (and churning, absent from this set, as d^(5/3)), so one normalised "
              "table does not serve every displacement exactly.",
          "", "### Line pressure drops at P/M full-displacement flow", "",
          "| line | P/M (cc/rev) | rpm | q (L/min) | Re | laminar (kPa) | Blasius (kPa) | model (kPa) | "
          "loss (W) |", "|---|---|---|---|---|---|---|---|---|"]
    for label, cc, rpm, q, re, lam, turb, model, ploss in line_drops():
        L.append(f"| {label} | {cc:.0f} | {rpm:.0f} | {q * 6e4:.1f} | {re:.0f} | {lam / 1e3:.1f} | "
                 f"{turb / 1e3:.1f} | {model / 1e3:.1f} | {ploss:.1f} |")
    L += ["", "Below Re 2000 the model is Hagen-Poiseuille, above 4000 Blasius, smoothstep-blended between "
              "(the two curves cross at Re ~1190, so the blend sits between them and rises monotonically)."]
    return "\n".join(L) + "\n"
