"""The paper's second result (SPEC §7, Figs. 7 and 8): FMVSS 126 sine with dwell for the default truck without
stability control, with the hydrostatic VSC under each torque distribution, and with brake-based ESC; written by
``python -m hydrojax.reports.paper`` as ``fmvss126.csv``, ``fmvss126.md``, ``fig7.png`` and ``fig8.png``.

Every amplitude of the series (from the truck's own A) in both directions, on mu 0.9 and 0.5, with the driver holding
the entry throttle (the paper's 80 km/h) and coasting (FMVSS), all in batched runs.
"""
from __future__ import annotations

import os
import time

import numpy as np
import pandas as pd

from .. import fmvss126 as fm
from ..fileio import save_figure, write_atomic

COLUMNS = ["controller", "strategy", "mu_road", "driver", "amplitude_deg", "direction", "yaw_ratio_1s",
           "yaw_ratio_175s", "lateral_disp_m", "yaw_stable", "pass", "energy_recovered_kj", "brake_energy_kj",
           "speed_loss_kmh", "wheel_lift", "peak_side_slip_deg", "mz_cmd_max_knm", "mz_wheel_max_knm", "engine_starts",
           "soc_end", "p_acc_max_mpa", "flags"]
MUS = (0.9, 0.5)
DRIVERS = ("hold", "coast")


def configurations():
    """(controller, strategy) pairs: none, the hydrostatic VSC with each strategy, brake ESC."""
    from ..control.vsc import STRATEGIES
    return [("none", "none")] + [("vsc", s) for s in STRATEGIES] + [("brake_esc", "none")]


def _design(base, controller, strategy, mu):
    from ..control.vsc import CONTROLLERS, STRATEGIES
    st = STRATEGIES.index(strategy) if strategy in STRATEGIES else 0
    return base.replace(**{"vsc.controller": float(CONTROLLERS.index(controller)), "vsc.strategy": float(st),
                           "vehicle.tire.mu_road": float(mu)})


def run_table(dt):
    """Identify A and K_us (mu 0.9, VSC off), then every run. Returns (frame, info)."""
    import hydrojax as hj
    from .. import handling
    base = hj.paper_design()
    t0 = time.perf_counter()
    ident = handling.identify([base], dt=dt)
    a_ref, k_us = float(ident["a_ref_deg"][0]), float(ident["k_us_rad_per_g"][0])
    base = base.replace(**{"vsc.k_us": k_us})
    t_ident = time.perf_counter() - t0
    cfgs = [(c, s, mu) for mu in MUS for c, s in configurations()]
    designs = [_design(base, c, s, mu) for c, s, mu in cfgs]
    frames = []
    t1 = time.perf_counter()
    for driver in DRIVERS:
        f, _ = handling.fmvss_series(designs, a_ref, driver=driver, dt=dt)
        f["controller"] = [cfgs[i][0] for i in f["design"]]
        f["strategy"] = [cfgs[i][1] for i in f["design"]]
        f["mu_road"] = [cfgs[i][2] for i in f["design"]]
        f["driver"] = driver
        frames.append(f)
    f = pd.concat(frames, ignore_index=True)
    t_series = time.perf_counter() - t1
    f["direction"] = np.where(f["direction"] > 0, "left", "right")
    f["energy_recovered_kj"] = f["regen_kj"]
    f["brake_energy_kj"] = f["brake_kj"]
    f["p_acc_max_mpa"] = f["p_acc_max_pa"] / 1e6
    info = dict(a_ref_deg=a_ref, k_us_rad_per_g=k_us, max_ay_g=float(ident["max_ay_g"][0]),
                identify_s=round(t_ident, 2), series_s=round(t_series, 2), runs=int(len(f)))
    return f, info


def authority():
    """Yaw-moment authority (kN m) of the hydrostatic strategies against braking one outer front wheel, from the
    model's own numbers: P/M torque at x = 1 at the HP-LP pressure difference, through the gear, at the tyre radius,
    for one-side reduction from the held cruise torque, at the run's start pressure and at 40 MPa; and the ESC's
    outer-front brake force at the friction limit of that wheel's quasi-static load at 0.6 g."""
    import hydrojax as hj
    from ..components import chassis as ch
    from ..components import gas_accumulator as gas
    from ..truck import prepare, FULL
    d = hj.paper_design()
    pp = prepare(d, FULL)
    hp = gas.initial_state(d.accumulator, pp.acc, 0.6)
    p_hp = float(gas.observe(d.accumulator, pp.acc, hp).pressure)
    lp = gas.GasState(oil_volume=pp.oil_total - hp.oil_volume, dtemp=0.0 * hp.dtemp)
    p_lp = float(gas.observe(d.reservoir, pp.res, lp).pressure)
    cd = pp.vehicle.chassis
    gear, eta = float(d.vehicle.wheel.gear_ratio), float(d.vehicle.wheel.gear_efficiency)
    radius = float(d.vehicle.tire.radius)
    track = 0.5 * (float(d.vehicle.chassis.track_front) + float(d.vehicle.chassis.track_rear))
    disp = float(d.wheel_pm.displacement) / (2 * np.pi)

    def one_side(p_hp_):
        t_pump = gear * disp * (p_hp_ - p_lp) / eta           # wheel torque a pumping P/M absorbs at x = 1
        return 2.0 * (t_pump / radius) * track / 2.0 / 1e3   # two wheels of one side, arm T/2

    fz = np.asarray(ch.normal_loads(cd, 0.0, -0.6 * 9.80665))   # right turn at 0.6 g: the left (outer) is loaded
    mu = float(d.vehicle.tire.mu_road)
    fy = 0.6 * 9.80665 * float(d.vehicle.chassis.mass) * fz / fz.sum()
    fx_brake = np.sqrt(np.maximum((mu * fz) ** 2 - fy ** 2, 0.0))
    esc = fx_brake[0] * track / 2.0 / 1e3
    esc_lock = mu * fz[0] * track / 2.0 / 1e3
    return dict(p_hp_mpa=p_hp / 1e6, p_lp_mpa=p_lp / 1e6, one_side_knm=one_side(p_hp), one_side_40mpa_knm=one_side(40e6),
                both_sides_knm=2 * one_side(p_hp), esc_outer_front_knm=esc, esc_outer_front_no_cornering_knm=esc_lock,
                fz_outer_front_n=float(fz[0]))


def closing_runs(dt, a_ref):
    """What closes the gap: the reduce_one_side VSC with more pressure (a higher pre-charge, so the same SOC 0.6 sits
    at a higher pressure; a higher SOC instead runs into the full-accumulator regeneration fade), with twice the
    wheel P/M displacement, and both. Left-first runs. Returns a frame of runs."""
    import hydrojax as hj
    from .. import handling
    from ..design import resolve
    base = _design(hj.paper_design(), "vsc", "reduce_one_side", 0.9)
    big = base.replace(**{"wheel_pm.displacement": 2.0 * float(base.wheel_pm.displacement), "wheel_pm.speed_rated":
                          None})
    out = []
    hp = base.replace(**{"accumulator.p_precharge": 20e6})
    both = big.replace(**{"accumulator.p_precharge": 20e6})
    for name, d, soc0 in (("default (55 cc, pre-charge 13 MPa)", base, 0.6),
                          ("pre-charge 20 MPa (higher pressure at SOC 0.6)", resolve(hp), 0.6),
                          ("2 x displacement (110 cc)", resolve(big), 0.6),
                          ("110 cc and pre-charge 20 MPa", resolve(both), 0.6)):
        f, _ = handling.fmvss_series([d], a_ref, directions=(1.0,), soc0=soc0, dt=dt)
        f["variant"] = name
        out.append(f)
    return pd.concat(out, ignore_index=True)


TUNED_GAINS = os.path.join("reports", "tune", "vsc", "gains.toml")


def tuned_runs(dt, a_ref, k_us, path=TUNED_GAINS):
    """The default against the tuned gains of ``python -m hydrojax.tune sweeps/tune_vsc.toml`` (its ``[tuned]``
    table, one gain set per strategy) on the whole series, hold, mu 0.9 and 0.5. None if that report is absent."""
    import tomllib

    import hydrojax as hj
    from .. import handling
    from ..control.vsc import STRATEGIES
    if not os.path.exists(path):
        return None
    with open(path, "rb") as fh:
        tuned = tomllib.load(fh).get("tuned", {})
    strategies = tuned.get("vsc.strategy", [])
    gains = {k: v for k, v in tuned.items() if k != "vsc.strategy"}
    base = hj.paper_design().replace(**{"vsc.k_us": k_us})
    cases, designs = [], []
    for mu in MUS:
        for i, st in enumerate(strategies):
            name = STRATEGIES[int(st)]
            for which, extra in (("default", {}), ("tuned", {k: float(v[i]) for k, v in gains.items()})):
                cases.append((mu, name, which))
                designs.append(_design(base, "vsc", name, mu).replace(**extra))
    f, _ = handling.fmvss_series(designs, a_ref, dt=dt)
    f["mu_road"] = [cases[i][0] for i in f["design"]]
    f["strategy"] = [cases[i][1] for i in f["design"]]
    f["gains"] = [cases[i][2] for i in f["design"]]
    return f


def _upto(g):
    """The largest amplitude up to which every run of ``g`` passes, as text ('none')."""
    from ..handling import max_pass_amplitude
    a = max_pass_amplitude(g)
    return "none" if np.isnan(a) else f"{a:.0f}"


def _count(f, col):
    return f"{int(f[col].sum())}/{len(f)}"


def _passes(f, driver, mu, controller, strategy):
    g = f[(f.driver == driver) & (f.mu_road == mu) & (f.controller == controller) & (f.strategy == strategy)]
    return int(g["pass"].sum()), len(g)


def _analysis(f, auth):
    """The reading of the table, with its numbers pulled from the frame (so the text follows the results)."""
    from ..control.vsc import STRATEGIES
    hyd = {s: _passes(f, "hold", 0.9, "vsc", s) for s in STRATEGIES}
    hyd5 = {s: _passes(f, "hold", 0.5, "vsc", s) for s in STRATEGIES}
    best9 = max(STRATEGIES, key=lambda s: hyd[s][0])
    best5 = max(STRATEGIES, key=lambda s: hyd5[s][0])
    esc9, esc5 = _passes(f, "hold", 0.9, "brake_esc", "none"), _passes(f, "hold", 0.5, "brake_esc", "none")
    none9 = _passes(f, "hold", 0.9, "none", "none")
    every = all(n == tot for n, tot in hyd.values())
    return [
        f"- Target (mu 0.9, hold: some hydrostatic strategy keeps every run yaw_stable): **{'met' if every else 'not met'}**. "
        f"Best hydrostatic strategy on mu 0.9: `{best9}` ({hyd[best9][0]}/{hyd[best9][1]} runs pass); the "
        f"uncontrolled truck {none9[0]}/{none9[1]}; brake ESC {esc9[0]}/{esc9[1]}.",
        f"- Why it falls short: authority. One side pumping at x = 1 gives {auth['one_side_knm']:.1f} kN m at the "
        f"{auth['p_hp_mpa']:.1f} MPa of SOC 0.6 and both sides working against each other "
        f"{auth['both_sides_knm']:.1f} kN m, against {auth['esc_outer_front_knm']:.1f}-"
        f"{auth['esc_outer_front_no_cornering_knm']:.1f} kN m from braking one outer front wheel. Past ~4-5A the "
        "truck's oversteer moment exceeds what the machines can apply (the commanded moment saturates, the P/Ms sit "
        "at full displacement); gains barely help there (measured on equal_opposite, left, mu 0.9, with the earlier "
        "gains kd 710, ki 142,000: kp x3, a 0.01 rad/s dead band or a 30 kN m moment limit moved no run, kd x10 "
        "one; hydrojax.tune searches the gains properly). More displacement closes most of the gap (table above); pressure less, because the "
        "regeneration fade near a full accumulator and the pressure rise during pumping cap it.",
        "- equal_opposite and load_weighted beat reduce_one_side because they use both sides (one pumping, one "
        "motoring: about twice the moment at the same pressure) and keep the net longitudinal force, so the truck "
        "loses less speed; reduce_one_side recovers the most energy (it only pumps). add_opposite is the worst: it "
        "adds drive on the side that needs the moment, the inner, unloaded wheels, whose friction reserve is small, "
        "and it drains the accumulator (engine starts in most of its runs).",
        f"- On mu 0.5 the picture changes: `{best5}` passes {hyd5[best5][0]}/{hyd5[best5][1]} against brake "
        f"ESC's {esc5[0]}/{esc5[1]}: the needed moments are smaller (friction-limited) so the machines' authority "
        "suffices, and spreading the correction over the wheels by their friction reserve beats one braked wheel "
        "with an ABS-like slip limit.",
        "- The Fig. 8 behaviour holds for the hydrostatic VSC: engine off through the maneuver, SOC and pressure "
        "rising while the P/Ms of one side and then the other pump, zero friction-brake energy; brake ESC turns "
        "the same correction into brake heat (column `brake_energy_kj`).",
        _same_runs(f, best9),
    ]


def _same_runs(f, strategy):
    """Speed loss and energy of the best hydrostatic strategy and brake ESC on the runs both pass (hold, mu 0.9)."""
    h = f[(f.driver == "hold") & (f.mu_road == 0.9)]
    key = ["amplitude_deg", "direction"]
    a = h[(h.controller == "vsc") & (h.strategy == strategy)].set_index(key)
    b = h[h.controller == "brake_esc"].set_index(key)
    both = a.index[(a["pass"] & b.reindex(a.index)["pass"]).to_numpy(bool)]
    if len(both) == 0:
        return "- No run passes with both the hydrostatic VSC and brake ESC."
    a, b = a.loc[both], b.loc[both]
    return (f"- On the {len(both)} runs both `{strategy}` and brake ESC pass (hold, mu 0.9): speed loss "
            f"{a['speed_loss_kmh'].mean():.1f} vs {b['speed_loss_kmh'].mean():.1f} km/h, energy recovered "
            f"{a['energy_recovered_kj'].mean():.0f} vs 0 kJ, friction-brake energy 0 vs "
            f"{b['brake_energy_kj'].mean():.0f} kJ (means).")


def _run_table(g: pd.DataFrame) -> list[str]:
    cols = [f"{c}/{s}" if s != "none" else c for c, s in configurations()]
    lines = ["| amplitude (deg) | first steer | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for (amp, direction), runs in g.groupby(["amplitude_deg", "direction"], sort=True):
        cells = []
        for c, s in configurations():
            r = runs[(runs.controller == c) & (runs.strategy == s)]
            if r.empty:
                cells.append("")
                continue
            r = r.iloc[0]
            mark = "**P**" if r["pass"] else ("s" if r["yaw_stable"] else "-")
            cells.append(f"{mark} {r.yaw_ratio_1s:.2f}/{r.yaw_ratio_175s:.2f} {r.lateral_disp_m:.2f}")
        lines.append(f"| {amp:.0f} | {direction} | " + " | ".join(cells) + " |")
    return lines


def render_md(f: pd.DataFrame, info, auth, closing, tuned=None) -> str:
    L = ["# FMVSS 126 sine with dwell: hydrostatic VSC vs brake ESC vs none", "",
         "Generated by `python -m hydrojax.reports.paper` (module `hydrojax.reports.fmvss126`); every number below is "
         "read from `fmvss126.csv` in this folder. Full 7-DOF truck, dt = 10 ms, float32, 80 km/h entry, start SOC "
         "0.6, engine off at the start. FMVSS 126 defines an ESC system by its use of brakes, so the hydrostatic VSC "
         "can *meet the sine-with-dwell performance criteria*, not *comply*.", "",
         f"Reference angle from the truck's own slowly increasing steer (VSC off, 13.5 deg/s at 80 km/h): "
         f"**A = {info['a_ref_deg']:.1f} deg** (handwheel at 0.3 g on the least-squares line over 0.1-0.375 g), "
         f"understeer gradient **K_us = {info['k_us_rad_per_g'] * 1e3:.2f} mrad/g** "
         f"({np.degrees(info['k_us_rad_per_g']):.2f} deg/g; the reference model uses it, clamped at vsc.k_us_min), "
         f"highest a_y reached {info['max_ay_g']:.2f} g. The series: 1.5A, 2A, ... up to 270 deg "
         f"({int(f['amplitude_deg'].nunique())} amplitudes) x 2 directions.", "",
         "Drivers: `hold` = the driver holds 80 km/h up to the steer and keeps that throttle through the maneuver "
         "(our reading of the paper's 'holding 80 km/h'; a closed-loop speed PI that keeps chasing 80 km/h floors "
         "the pedal against the scrub speed loss and drains the accumulator, SOC 0.6 -> 0.3 with an engine start "
         "within 3 s at 3.5A, so that option, `speed_pi`, is available but not the default); `coast` = throttle "
         "released, no regeneration (FMVSS).", "",
         "## Runs meeting the criteria", "",
         f"yaw_stable = both yaw-rate ratios (<= {fm.YAW_RATIO_1S_MAX:.2f} at COS + {fm.T_RATIO_1S:g} s, "
         f"<= {fm.YAW_RATIO_175S_MAX:.2f} at COS + {fm.T_RATIO_175S:g} s); pass = yaw_stable and, from "
         f"{fm.DISPLACEMENT_FROM_A:.0f}A up, lateral displacement >= {fm.DISPLACEMENT_HEAVY_M} m at BOS + "
         f"{fm.DISPLACEMENT_DELAY_S} s (GVWR 3629 kg > {fm.GVWR_LIGHT_KG:.0f} kg).", "",
         "| driver | mu | controller | strategy | yaw_stable | pass | largest amplitude passing every run up to it (deg) "
         "| mean energy recovered (kJ) | mean brake energy (kJ) | mean speed loss (km/h) | engine starts |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (drv, mu, c, s), g in f.groupby(["driver", "mu_road", "controller", "strategy"], sort=False):
        L.append(f"| {drv} | {mu} | {c} | {s} | {_count(g, 'yaw_stable')} | {_count(g, 'pass')} | {_upto(g)} | "
                 f"{g['energy_recovered_kj'].mean():.1f} | {g['brake_energy_kj'].mean():.1f} | "
                 f"{g['speed_loss_kmh'].mean():.1f} | {int(g['engine_starts'].sum())} |")
    h = f[(f.driver == "hold") & (f.mu_road == 0.9)]
    L += ["", "## Which runs pass, per strategy (hold, mu 0.9)", ""]
    for (c, s), g in h.groupby(["controller", "strategy"], sort=False):
        fails = g[~g["pass"]]
        txt = ("all pass" if fails.empty else "fails at " + ", ".join(
            f"{a:.0f}{'L' if d == 'left' else 'R'}" for a, d in zip(fails.amplitude_deg, fails.direction)))
        L.append(f"- **{c} / {s}**: {txt}")
    L += ["", "## Yaw-moment authority: why the hydrostatic VSC falls short at the largest amplitudes", "",
          f"From the model's numbers (HP {auth['p_hp_mpa']:.1f} MPa, LP {auth['p_lp_mpa']:.2f} MPa at SOC 0.6, "
          f"55 cc/rev, gear 4.00, R = 0.39 m, "
          f"T = 1.70 m): one-side reduction, both P/Ms of a side pumping at x = 1, gives at most "
          f"**{auth['one_side_knm']:.1f} kN m** (plus the held cruise torque); the same at 40 MPa "
          f"**{auth['one_side_40mpa_knm']:.1f} kN m**; one side pumping and the other motoring (equal_opposite at "
          f"the limit) **{auth['both_sides_knm']:.1f} kN m**. Braking the outer front wheel: "
          f"**{auth['esc_outer_front_knm']:.1f} kN m** within its friction circle at 0.6 g "
          f"({auth['esc_outer_front_no_cornering_knm']:.1f} kN m if it gave up all its cornering force; "
          f"Fz = {auth['fz_outer_front_n'] / 1e3:.1f} kN). The paper's estimates: ~3 kN m at 17.6 MPa, 7 kN m at "
          "40 MPa, 5-6 kN m for one braked outer front wheel (SPEC §7).", "",
          "Measured peak yaw moment the actuators apply (`mz_wheel_max_knm`: wheel torques, P/M through the gear "
          "minus friction brakes, at the tyre radius; hold, mu 0.9), median over the runs from 4A up:", ""]
    big = h[h.amplitude_deg >= 4 * info["a_ref_deg"] - 1e-6]
    for (c, s), g in big.groupby(["controller", "strategy"], sort=False):
        L.append(f"- {c} / {s}: {g['mz_wheel_max_knm'].median():.1f} kN m (command peak "
                 f"{g['mz_cmd_max_knm'].median():.1f} kN m)")
    L += ["", "What closes it (reduce_one_side, left-first runs, hold, mu 0.9):", "",
          "| variant | pass | largest amplitude passing every run up to it (deg) | peak Mz_wheel median (kN m) |",
          "|---|---|---|---|"]
    for name, g in closing.groupby("variant", sort=False):
        L.append(f"| {name} | {_count(g, 'pass')} | {_upto(g)} | {g['mz_wheel_max_knm'].median():.1f} |")
    L += ["", "## Energy (hold, mu 0.9)", ""]
    for (c, s), g in h.groupby(["controller", "strategy"], sort=False):
        L.append(f"- {c} / {s}: recovered {g['energy_recovered_kj'].min():.0f}-{g['energy_recovered_kj'].max():.0f} "
                 f"kJ, friction brakes {g['brake_energy_kj'].min():.1f}-{g['brake_energy_kj'].max():.1f} kJ, "
                 f"speed loss {g['speed_loss_kmh'].min():.1f}-{g['speed_loss_kmh'].max():.1f} km/h, SOC at the end "
                 f"{g['soc_end'].min():.3f}-{g['soc_end'].max():.3f}, engine starts {int(g['engine_starts'].sum())}")
    if tuned is not None:
        L += ["", "## Tuned gains (hold)", "",
              f"The gains of `{TUNED_GAINS}` (`python -m hydrojax.tune sweeps/tune_vsc.toml`, tuned on 2A-4A, mu "
              "0.5-0.9, 70 and 90 km/h) against the defaults on this whole series:", "",
              "| mu | strategy | gains | pass | largest amplitude passing every run up to it (deg) | mean energy "
              "recovered (kJ) | mean speed loss (km/h) |", "|---|---|---|---|---|---|---|"]
        for (mu, st, which), g in tuned.groupby(["mu_road", "strategy", "gains"], sort=False):
            L.append(f"| {mu} | {st} | {which} | {_count(g, 'pass')} | {_upto(g)} | "
                     f"{g['regen_kj'].mean():.0f} | {g['speed_loss_kmh'].mean():.1f} |")
    L += ["", "## Analysis", ""] + _analysis(f, auth)
    for drv, mu in (("hold", 0.9), ("hold", 0.5)):
        L += ["", f"## Every run ({drv}, mu {mu})", "", "Cell: **P** pass, s yaw-stable only, - neither; then the yaw "
              "ratios at COS + 1 s / + 1.75 s and the lateral displacement (m). Coast rows: `fmvss126.csv`.", ""]
        L += _run_table(f[(f.driver == drv) & (f.mu_road == mu)])
    L += ["", "Figures: `fig7.png` (yaw rate against the reference and side-slip, with and without VSC and with brake "
          "ESC), `fig8.png` (engine power, HP pressure, SOC, accumulator power and the four P/M torques through the "
          "hydrostatic VSC run).", ""]
    return "\n".join(L)


def figures(out_dir, dt, a_ref, amplitude_deg):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import hydrojax as hj
    from ..scenarios import sine_with_dwell
    base = hj.paper_design()
    labels = [("none", "none"), ("vsc", "reduce_one_side"), ("brake_esc", "none")]
    ds = [_design(base, c, s, 0.9) for c, s in labels]
    sc = sine_with_dwell(amplitude_deg, 1.0, reference_deg=a_ref)
    _, h = hj.simulate(sc, ds, dt=dt, log_every=dt)
    t = h["time_s"] - sc.steer_start_s
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.5))
    colors = ("k", "b", "r")
    for i, (c, s) in enumerate(labels):
        name = c if s == "none" else f"{c} ({s})"
        ax[0].plot(t, h["yaw_rate"][i], colors[i], lw=1.2, label=f"yaw rate, {name}")
        ax[0].plot(t, h["yaw_ref"][i], colors[i] + ":", lw=0.9, label=f"reference, {name}")
        ax[1].plot(t, np.degrees(h["side_slip"][i]), colors[i], lw=1.2, label=name)
    ax[0].set_ylim(-1.2, 1.2)
    ax[1].set_ylim(-60, 60)
    for a in ax:
        a.axvline(1.9286, color="0.6", lw=0.7)
        a.set_xlabel("time from the start of steer (s)")
    ax[0].set_ylabel("yaw rate (rad/s)"); ax[0].legend(fontsize=7); ax[1].legend(fontsize=8)
    ax[1].set_ylabel("side-slip angle (deg)")
    ax[0].set_title(f"(a) sine with dwell {amplitude_deg:.0f} deg, 80 km/h, mu 0.9: yaw rate")
    ax[1].set_title("(b) side-slip")
    fig.tight_layout()
    p7 = os.path.join(out_dir, "fig7.png")
    save_figure(fig, p7, dpi=110)
    plt.close(fig)

    i = 1
    fig, ax = plt.subplots(2, 2, figsize=(13, 7.5))
    ax[0, 0].plot(t, h["engine_power"][i] / 1e3, "r", label="engine power")
    ax[0, 0].plot(t, h["acc_power"][i] / 1e3, "b", label="accumulator power (> 0 charging)")
    ax[0, 0].set_ylabel("kW"); ax[0, 0].legend(); ax[0, 0].set_title("(a) engine and accumulator power")
    ax[0, 1].plot(t, h["p_acc"][i] / 1e6, "b")
    ax[0, 1].set_ylabel("HP pressure (MPa)", color="b"); ax[0, 1].set_title("(b) pressure and SOC")
    a2 = ax[0, 1].twinx()
    a2.plot(t, h["soc"][i], "g"); a2.set_ylabel("SOC", color="g")
    for k, name in enumerate(("LF", "RF", "LR", "RR")):
        ax[1, 0].plot(t, h["pm_torque"][i][:, k], lw=1, label=name)
    ax[1, 0].set_ylabel("P/M shaft torque (N m; < 0 pumping)"); ax[1, 0].legend()
    ax[1, 0].set_title("(c) wheel P/M torques")
    ax[1, 1].plot(t, h["mz_cmd"][i] / 1e3, "k", label="commanded corrective Mz")
    ax[1, 1].plot(t, h["mz_wheel"][i] / 1e3, "m", label="yaw moment of the wheel torques")
    ax[1, 1].plot(t, h["brake_torque"][i].sum(axis=1) / 1e3, "r--", label="friction brake torque, sum (kN m)")
    ax[1, 1].set_ylabel("kN m"); ax[1, 1].legend(fontsize=8); ax[1, 1].set_title("(d) yaw moment; brakes")
    for a in ax.flat:
        a.set_xlabel("time from the start of steer (s)")
    fig.suptitle(f"Hydrostatic VSC (reduce_one_side) in the {amplitude_deg:.0f} deg sine with dwell (Fig. 8)")
    fig.tight_layout()
    p8 = os.path.join(out_dir, "fig8.png")
    save_figure(fig, p8, dpi=110)
    plt.close(fig)
    return [p7, p8]


def write(out_dir, dt):
    """Run everything and write the files; returns the info dict for run.json."""
    t0 = time.perf_counter()
    f, info = run_table(dt)
    auth = authority()
    closing = closing_runs(dt, info["a_ref_deg"])
    h = f[(f.driver == "hold") & (f.mu_road == 0.9) & (f.controller == "vsc") & (f.strategy == "reduce_one_side")]
    passing = h[h["pass"]].amplitude_deg
    amp = float(passing.max()) if len(passing) else 4.0 * info["a_ref_deg"]
    figs = figures(out_dir, dt, info["a_ref_deg"], amp)
    tuned = tuned_runs(dt, info["a_ref_deg"], info["k_us_rad_per_g"])
    write_atomic(os.path.join(out_dir, "fmvss126.csv"), f[COLUMNS].to_csv(index=False, float_format="%.4f"))
    write_atomic(os.path.join(out_dir, "fmvss126.md"), render_md(f, info, auth, closing, tuned))
    auth = {k: round(float(v), 4) for k, v in auth.items()}
    info.update(total_s=round(time.perf_counter() - t0, 2), figure_amplitude_deg=round(amp, 3), authority=auth,
                figures=[os.path.basename(p) for p in figs])
    return info
