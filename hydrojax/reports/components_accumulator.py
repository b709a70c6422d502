"""Gas accumulator section of reports/components.md: BB accuracy against CoolProp, stored energy, cycle losses.

The functions that compute the numbers are public so that ``tests/test_gas_accumulator.py`` checks exactly what this
section prints. Everything runs in float64 (``jax.enable_x64``); CoolProp is imported only where it is needed.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..components import gas_accumulator as ga
from ..units import MPA

__all__ = ["T_GRID", "P_GRID_MPA", "TAU_GRID", "FOAM_GRID", "bb_error_table", "simulate_flow", "stored_energy",
           "cycle_losses", "section"]

T_GRID = (220.0, 260.0, 298.0, 340.0, 380.0, 420.0)                    # K
P_GRID_MPA = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0)            # MPa
TAU_GRID = (1e-6, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1e3, 1e4, 1e9)   # s (1e-6, 1e9: the limits)
FOAM_GRID = (0.0, 0.5, 3.0)
CYCLE = dict(oil_swing=0.030, t_charge=10.0, t_hold=10.0, t_discharge=10.0, dt=0.02)   # the loss cycle


def bb_error_table(T_grid=T_GRID, p_grid_mpa=P_GRID_MPA) -> np.ndarray:
    """BB pressure error in % at CoolProp's density for (T, p): rows T, columns p."""
    from CoolProp.CoolProp import PropsSI  # optional: CoolProp (the test extra) only for this table
    err = np.zeros((len(T_grid), len(p_grid_mpa)))
    with jax.enable_x64(True):
        for i, T in enumerate(T_grid):
            for j, p in enumerate(p_grid_mpa):
                rho = PropsSI("Dmass", "T", T, "P", p * MPA, "Nitrogen")
                err[i, j] = 100.0 * (float(ga.pressure(T, 1.0 / rho)) / (p * MPA) - 1.0)
    return err


@jax.jit
def _run(params, state0, q, dt):
    consts = ga.prepare(params)
    out0 = ga.observe(params, consts, state0)

    def body(carry, qk):
        st, p_prev = carry
        st, out = ga.step(params, consts, st, qk, dt)
        work = 0.5 * (p_prev + out.pressure) * qk * dt        # trapezoid of p dV into the gas
        return (st, out.pressure), (out, work)

    _, (outs, work) = jax.lax.scan(body, (state0, out0.pressure), q)
    return out0, outs, work


def simulate_flow(params: ga.GasParams, q, dt, state0: ga.GasState | None = None):
    """Run a flow profile ``q`` (m^3/s per step) from ``state0`` (default: no oil, gas at the wall temperature).

    Returns (outputs at the start, stacked outputs after each step, work into the gas per step, J). float64."""
    with jax.enable_x64(True):
        if state0 is None:
            state0 = ga.GasState(oil_volume=jnp.zeros(()), dtemp=jnp.zeros(()))
        return _run(params, state0, jnp.asarray(q, dtype=jnp.float64), float(dt))


def _charge(params, oil_end, n):
    out0, outs, work = simulate_flow(params, np.full(n, oil_end / 10.0), 10.0 / n)
    p = np.concatenate([[float(out0.pressure)], np.asarray(outs.pressure)])
    T = np.concatenate([[float(out0.temperature)], np.asarray(outs.temperature)])
    W = np.concatenate([[0.0], np.cumsum(np.asarray(work))])
    oil = float(params.volume) - np.concatenate([[float(out0.gas_volume)], np.asarray(outs.gas_volume)])
    return dict(oil=oil, pressure=p, temperature=T, work=W, outputs=outs)


def stored_energy(params: ga.GasParams | None = None, n: int = 4000) -> dict:
    """Oil taken, work stored and final temperature charging from empty to p_max, isothermal and adiabatic.

    Isothermal: tau = 1e-6 s, charged to oil_max; adiabatic: no foam, tau = 1e9 s, interpolated at p = p_max.
    ``isothermal_reference`` is the BB integral of p dV at T_wall by scipy quadrature (independent of the step)."""
    from scipy.integrate import quad  # heavy: scipy only for the reference integral
    params = params or ga.GasParams()
    with jax.enable_x64(True):
        consts = ga.prepare(params)
        oil_max = float(consts.oil_max)
        iso = _charge(params.replace(tau=1e-6), oil_max, n)
        # charged past the ~75 % of oil_max where the adiabat reaches p_max
        adi = _charge(params.replace(tau=1e9, foam_ratio=0.0), 0.8 * oil_max, n)
        p_max = float(params.p_max)
        pa = adi["pressure"]
        if pa[-1] < p_max:
            raise ValueError("adiabatic charge did not reach p_max; extend it")
        interp = lambda key: float(np.interp(p_max, pa, adi[key]))
        m, Tw = float(consts.mass), float(params.T_wall)
        v0, v1 = float(consts.v_precharge), (float(params.volume) - oil_max) / m
        ref = m * quad(lambda v: float(ga.pressure(Tw, v)), v1, v0, epsabs=0.0, epsrel=1e-12)[0]
    return dict(mass=m, oil_max=oil_max, isothermal_work=float(iso["work"][-1]),
                isothermal_pressure=float(iso["pressure"][-1]),
                isothermal_max_dtemp=float(np.max(np.abs(iso["temperature"] - Tw))),
                isothermal_reference=ref, adiabatic_oil=interp("oil"), adiabatic_work=interp("work"),
                adiabatic_temperature=interp("temperature"), adiabatic_trace=adi)


def _cycle_profile(oil_swing, t_charge, t_hold, t_discharge, dt):
    nc, nh, nd = (int(round(t / dt)) for t in (t_charge, t_hold, t_discharge))
    return np.concatenate([np.full(nc, oil_swing / t_charge), np.zeros(nh), np.full(nd, -oil_swing / t_discharge)])


def cycle_losses(taus=TAU_GRID, foams=FOAM_GRID, base: ga.GasParams | None = None, **cycle) -> dict:
    """Charge / hold / discharge from empty at the wall temperature: loss = work in - work out (J), per (foam, tau).

    Also returns the work in over the charge and the energy-closure residual (change of internal energy + heat to
    wall - net work), both per (foam, tau)."""
    base = base or ga.GasParams()
    cyc = dict(CYCLE, **cycle)
    q = _cycle_profile(cyc["oil_swing"], cyc["t_charge"], cyc["t_hold"], cyc["t_discharge"], cyc["dt"])
    F, TAU = np.meshgrid(np.asarray(foams, float), np.asarray(taus, float), indexing="ij")
    with jax.enable_x64(True):
        batch = base.replace(tau=TAU.ravel(), foam_ratio=F.ravel())
        batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float64), (TAU.size,)), batch)
        state0 = ga.GasState(oil_volume=jnp.zeros(TAU.size), dtemp=jnp.zeros(TAU.size))
        run = jax.vmap(_run, in_axes=(0, 0, None, None))
        out0, outs, work = run(batch, state0, jnp.asarray(q), float(cyc["dt"]))
        work = np.asarray(work)                                         # (batch, steps)
        loss = work.sum(axis=1)
        work_in = np.where(q > 0, work, 0.0).sum(axis=1)
        closure = (np.asarray(outs.internal_energy[:, -1]) - np.asarray(out0.internal_energy)
                   + np.asarray(outs.heat_to_wall).sum(axis=1) - loss)
        end_p = np.asarray(outs.pressure[:, int(round(cyc["t_charge"] / cyc["dt"])) - 1])
    shape = TAU.shape
    return dict(taus=np.asarray(taus, float), foams=np.asarray(foams, float), loss=loss.reshape(shape),
                work_in=work_in.reshape(shape), closure=closure.reshape(shape),
                end_charge_pressure=end_p.reshape(shape),
                cycle=cyc)


def _fmt_tau(t):
    return {1e-6: "1e-6 (isothermal)", 1e9: "1e9 (adiabatic)"}.get(t, f"{t:g}")


def section() -> str:
    """Markdown for reports/components.md."""
    lines = ["## Gas accumulator (Beattie-Bridgeman nitrogen, paper eqs. 6-7)", ""]
    err = bb_error_table()
    lines += ["BB pressure error against CoolProp nitrogen at the same density, % (rows: T in K, columns: p in MPa). "
              "SPEC §3.3 expects ~0.7 % up to 20 MPa over 220-420 K and -3.4 % at 40 MPa / 300 K.", "",
              "| T \\ p | " + " | ".join(f"{p:g}" for p in P_GRID_MPA) + " |",
              "|---|" + "---|" * len(P_GRID_MPA)]
    for T, row in zip(T_GRID, err):
        lines.append(f"| {T:g} | " + " | ".join(f"{e:+.2f}" for e in row) + " |")
    e = stored_energy()
    lines += ["", "Stored energy, default HP accumulator (75.7 L shell, 13 MPa / 298 K pre-charge, 40 MPa max), "
              f"gas mass {e['mass']:.3f} kg:", "",
              "| charge to 40 MPa | oil taken (L) | work stored (MJ) | final gas temperature (K) |",
              "|---|---|---|---|",
              f"| isothermal (tau = 1e-6 s) | {1e3 * e['oil_max']:.2f} | {1e-6 * e['isothermal_work']:.4f} "
              f"(BB quadrature {1e-6 * e['isothermal_reference']:.4f}) | "
              f"{298.0 + e['isothermal_max_dtemp']:.3f} (max) |",
              f"| adiabatic (no foam, tau = 1e9 s) | {1e3 * e['adiabatic_oil']:.2f} | "
              f"{1e-6 * e['adiabatic_work']:.4f} | "
              f"{e['adiabatic_temperature']:.1f} |"]
    c = cycle_losses()
    cyc = c["cycle"]
    lines += ["", f"Charge / hold / discharge loss (work in - work out) as % of the work in: "
              f"{1e3 * cyc['oil_swing']:g} L in {cyc['t_charge']:g} s, hold {cyc['t_hold']:g} s, out in "
              f"{cyc['t_discharge']:g} s, from empty at 298 K, dt = {cyc['dt']:g} s. Work in "
              f"{1e-3 * c['work_in'].min():.0f}-{1e-3 * c['work_in'].max():.0f} kJ.", "",
              "| tau (s) | " + " | ".join(f"foam {f:g}" for f in c["foams"]) + " |",
              "|---|" + "---|" * len(c["foams"])]
    rel = 100.0 * c["loss"] / c["work_in"]
    for j, t in enumerate(c["taus"]):
        cells = (f"{abs(r) if abs(r) < 5e-4 else r:.3f}" for r in rel[:, j])    # no "-0.000"
        lines.append(f"| {_fmt_tau(t)} | " + " | ".join(cells) + " |")
    limits = np.abs(rel[:, [0, -1]]).max()
    lines += ["", f"In both limits |loss| <= {limits:.1e} % of the work in (integrator error); the loss peaks for tau "
              "near the cycle's 10 s phases and foam lowers it at every tau. Energy closure over these cycles "
              "(change of "
              f"gas + foam energy + heat to wall - net work): max {np.max(np.abs(c['closure'])):.2g} J.",
              "", "Simplifications: tau and the foam ratio are quoted at the pre-charge state (hA and mf*cf constant); "
              "no tabulated reference equation of state yet (BB only).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(section())
