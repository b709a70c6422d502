"""The paper's second result (SPEC §7, Figs. 7 and 8): FMVSS 126 sine with dwell for the truck without stability
control, with the hydrostatic VSC under each torque distribution, and with brake-based ESC, on both chassis presets
(``paper`` and ``pickup``); written by ``python -m hydrojax.reports.paper`` as ``fmvss126.csv``, ``fmvss126.md``,
``fig7.png``, ``fig8.png`` (paper chassis) and ``fig7_pickup.png``, ``fig8_pickup.png``.

Every amplitude of each chassis' series (from its own A) in both directions, on mu 0.9 and 0.5, at the FMVSS 126
load, with the driver coasting (S7.9, the verdict) and holding the entry throttle (the paper's reading, a labelled
variant), all in batched runs.
"""
from __future__ import annotations

import os
import time
import tomllib

import numpy as np
import pandas as pd

from .. import fmvss126 as fm
from .. import handling
from ..components import chassis as ch
from ..components import gas_accumulator as gas
from ..components.chassis import PRESETS
from ..components import pump_motor as pm
from ..components import wheel as wh
from ..components.pump_motor import PumpMotorParams
from ..control.vsc import CONTROLLERS, STRATEGIES, VSCParams, friction_reserve
from ..design import paper_design, resolve
from ..fileio import pyplot, save_figure, write_atomic
from ..handling import max_pass_amplitude
from ..scenarios import sine_with_dwell
from ..simulate import at_test_load, simulate
from ..truck import FULL, prepare

COLUMNS = ["chassis", "mass_kg", "k_us_deg_per_g", "controller", "strategy", "mu_road", "driver", "amplitude_deg",
           "direction", "yaw_ratio_1s", "yaw_ratio_175s", "lateral_disp_m", "yaw_stable", "pass",
           "energy_recovered_kj", "brake_energy_kj", "speed_loss_kmh", "wheel_lift", "peak_side_slip_deg",
           "mz_cmd_max_knm", "mz_wheel_max_knm", "mz_tyre_peak_knm", "engine_starts", "soc_end", "p_acc_max_mpa",
           "flags"]
MUS = (0.9, 0.5)
DRIVERS = ("coast", "hold")           # the verdict first (FMVSS 126 S7.9 coasts), then the paper's reading
CHASSIS = ("paper", "pickup")
VERDICT = "coast"


def configurations():
    """(controller, strategy) pairs: none, the hydrostatic VSC with each strategy, brake ESC."""
    return [("none", "none")] + [("vsc", s) for s in STRATEGIES] + [("brake_esc", "none")]


def _design(base, controller, strategy, mu):
    st = STRATEGIES.index(strategy) if strategy in STRATEGIES else 0
    return base.replace(**{"vsc.controller": float(CONTROLLERS.index(controller)), "vsc.strategy": float(st),
                           "vehicle.tire.mu_road": float(mu)})


def identified():
    """Per chassis preset: the paper design on it, its maneuver mass and its SIS identification (VSC off, mu 0.9)."""
    bases = [paper_design(chassis=c) for c in CHASSIS]
    ident = handling.identify(bases)
    out = {}
    for c, b, (_, row) in zip(CHASSIS, bases, ident.iterrows()):
        out[c] = dict(design=b.replace(**{"vsc.k_us": float(row["k_us_rad_per_g"])}),
                      mass_kg=float(b.vehicle.chassis.maneuver_mass), a_ref_deg=float(row["a_ref_deg"]),
                      k_us_rad_per_g=float(row["k_us_rad_per_g"]), max_ay_g=float(row["max_ay_g"]),
                      lift_g=float(row["lift_g"]), lift_g_static=float(row["lift_g_static"]))
    return out


def run_table(dt, presets=None):
    """Identify A and K_us per chassis (mu 0.9, VSC off) unless ``presets`` (:func:`identified`) are given, then
    every run of both. Returns (frame, info)."""
    t0 = time.perf_counter()
    presets = identified() if presets is None else presets
    t_ident = time.perf_counter() - t0
    cfgs = [(ch, c, s, mu) for ch in CHASSIS for mu in MUS for c, s in configurations()]
    designs = [_design(presets[ch]["design"], c, s, mu) for ch, c, s, mu in cfgs]
    a_ref = [presets[ch]["a_ref_deg"] for ch, *_ in cfgs]
    frames = []
    t1 = time.perf_counter()
    for driver in DRIVERS:
        f, _ = handling.fmvss_series(designs, a_ref, driver=driver, dt=dt)
        for k, col in enumerate(("chassis", "controller", "strategy", "mu_road")):
            f[col] = [cfgs[i][k] for i in f["design"]]
        f["driver"] = driver
        frames.append(f)
    f = pd.concat(frames, ignore_index=True)
    t_series = time.perf_counter() - t1
    f["mass_kg"] = [presets[c]["mass_kg"] for c in f["chassis"]]
    f["k_us_deg_per_g"] = [np.degrees(presets[c]["k_us_rad_per_g"]) for c in f["chassis"]]
    f["direction"] = np.where(f["direction"] > 0, "left", "right")
    f["energy_recovered_kj"] = f["regen_kj"]
    f["brake_energy_kj"] = f["brake_kj"]
    f["p_acc_max_mpa"] = f["p_acc_max_pa"] / 1e6
    info = dict(chassis={c: {k: v for k, v in p.items() if k != "design"} for c, p in presets.items()},
                identify_s=round(t_ident, 2), series_s=round(t_series, 2), runs=int(len(f)))
    return f, info


def authority(design):
    """Yaw-moment authority (kN m) of the hydrostatic strategies against braking one outer front wheel, from the
    model's own functions for ``design`` at its maneuver mass: a wheel P/M pumping at x = 1 at the entry speed and
    the HP-LP pressure difference (:func:`hydrojax.components.pump_motor.evaluate`, losses included), through the
    gear (:func:`hydrojax.components.wheel.gear_torque`), at the tyre radius, for one-side reduction from the held
    cruise torque, at the run's start pressure and at 40 MPa; and the ESC's outer-front brake force at the friction
    limit (:func:`hydrojax.control.vsc.friction_reserve` with the whole circle) of that wheel's quasi-static load
    (:func:`hydrojax.components.chassis.normal_loads`) at 0.6 g, its lateral force the load's share of m a_y."""
    scen = sine_with_dwell()
    d = at_test_load(design, scen)
    pp = prepare(d, FULL)
    hp = gas.initial_state(d.accumulator, pp.acc, 0.6)
    p_hp = float(gas.observe(d.accumulator, pp.acc, hp).pressure)
    lp = gas.GasState(oil_volume=pp.oil_total - hp.oil_volume, dtemp=0.0 * hp.dtemp)
    p_lp = float(gas.observe(d.reservoir, pp.res, lp).pressure)
    wheel, radius = d.vehicle.wheel, float(d.vehicle.tire.radius)
    omega_w = float(scen.v0) / radius
    track = 0.5 * (float(d.vehicle.chassis.track_front) + float(d.vehicle.chassis.track_rear))

    def one_side(p_hp_):
        out = pm.evaluate(d.wheel_pm, -1.0, float(wheel.gear_ratio) * omega_w, p_hp_ - p_lp, prepared=pp.wheel_pm)
        t_wheel = -float(wh.gear_torque(wheel, out.t_shaft, omega_w))   # the wheel torque a pumping P/M absorbs
        return 2.0 * (t_wheel / radius) * track / 2.0 / 1e3              # two wheels of one side, arm T/2

    a_y = 0.6 * 9.80665
    fz = np.asarray(ch.normal_loads(pp.vehicle.chassis, 0.0, -a_y))   # right turn at 0.6 g: the left (outer) is loaded
    mu = float(d.vehicle.tire.mu_road)
    fy = a_y * float(d.vehicle.chassis.mass) * fz / fz.sum()
    whole_circle = VSCParams(friction_margin=1.0)
    esc = float(friction_reserve(whole_circle, fz[0], fy[0], mu)) * track / 2.0 / 1e3
    esc_lock = float(friction_reserve(whole_circle, fz[0], 0.0, mu)) * track / 2.0 / 1e3
    return dict(p_hp_mpa=p_hp / 1e6, p_lp_mpa=p_lp / 1e6, one_side_knm=one_side(p_hp), one_side_40mpa_knm=one_side(40e6),
                both_sides_knm=2 * one_side(p_hp), esc_outer_front_knm=esc, esc_outer_front_no_cornering_knm=esc_lock,
                fz_outer_front_n=float(fz[0]))


def closing_runs(dt, presets):
    """What closes the gap, per chassis: the best hydrostatic strategy on mu 0.9 (equal_opposite here) with more
    pressure (a higher pre-charge, so the same SOC 0.6 sits at a higher pressure), with twice the wheel P/M
    displacement, and both; and what each actuator's speed is worth: the displacement control of a slow
    closed-circuit pump datasheet (0.3 s from zero to full stroke), and brake ESC with and without its modulator's
    dynamics. Left-first runs, coast. Returns a frame."""
    out = []
    for chassis, p in presets.items():
        base = _design(p["design"], "vsc", "equal_opposite", 0.9)
        big = base.replace(**{"wheel_pm.displacement": 2.0 * float(base.wheel_pm.displacement),
                              "wheel_pm.speed_rated": None})
        cases = (("default (55 cc, pre-charge 13 MPa)", base),
                 ("pre-charge 20 MPa (higher pressure at SOC 0.6)", resolve(base.replace(
                     **{"accumulator.p_precharge": 20e6}))),
                 ("2 x displacement (110 cc)", resolve(big)),
                 ("110 cc and pre-charge 20 MPa", resolve(big.replace(**{"accumulator.p_precharge": 20e6}))),
                 ("slow displacement control (0.3 s zero to full)", base.replace(**{"wheel_pm.rate_max": 1.0 / 0.3})),
                 ("brake ESC (as modelled)", _design(p["design"], "brake_esc", "none", 0.9)),
                 ("brake ESC, brakes without dynamics (5 ms, no rate limit)", _design(
                     p["design"], "brake_esc", "none", 0.9).replace(**{"vsc.esc_tau": 0.005, "vsc.esc_build_rate": 1e6,
                                                                        "vsc.esc_release_rate": 1e6})))
        f, _ = handling.fmvss_series([d for _, d in cases], [p["a_ref_deg"]] * len(cases), directions=(1.0,),
                                     dt=dt)
        f["variant"] = [cases[i][0] for i in f["design"]]
        f["chassis"] = chassis
        out.append(f)
    return pd.concat(out, ignore_index=True)


TUNED_GAINS = os.path.join("reports", "tune", "vsc", "gains.toml")


def tuned_runs(dt, presets, path=TUNED_GAINS):
    """The default against the tuned gains of ``python -m hydrojax.tune sweeps/tune_vsc.toml`` (its ``[tuned]``
    table, one gain set per strategy; tuned on the paper chassis) on the whole series of each chassis, coast, mu
    0.9 and 0.5. None if that report is absent."""
    if not os.path.exists(path):
        return None
    with open(path, "rb") as fh:
        tuned = tomllib.load(fh).get("tuned", {})
    strategies = tuned.get("vsc.strategy", [])
    gains = {k: v for k, v in tuned.items() if k != "vsc.strategy"}
    cases, designs, a_ref = [], [], []
    for chassis, p in presets.items():
        for mu in MUS:
            for i, st in enumerate(strategies):
                name = STRATEGIES[int(st)]
                for which, extra in (("default", {}), ("tuned", {k: float(v[i]) for k, v in gains.items()})):
                    cases.append((chassis, mu, name, which))
                    designs.append(_design(p["design"], "vsc", name, mu).replace(**extra))
                    a_ref.append(p["a_ref_deg"])
    f, _ = handling.fmvss_series(designs, a_ref, dt=dt)
    for k, col in enumerate(("chassis", "mu_road", "strategy", "gains")):
        f[col] = [cases[i][k] for i in f["design"]]
    return f


def _upto(g):
    """The largest amplitude up to which every run of ``g`` passes, as text ('none')."""
    a = max_pass_amplitude(g)
    return "none" if np.isnan(a) else f"{a:.0f}"


def _count(f, col):
    return f"{int(f[col].sum())}/{len(f)}"


def _sel(f, chassis=None, driver=VERDICT, mu=None, controller=None, strategy=None):
    m = f.driver == driver
    for col, v in (("chassis", chassis), ("mu_road", mu), ("controller", controller), ("strategy", strategy)):
        if v is not None:
            m &= f[col] == v
    return f[m]


def best_hydrostatic(f, chassis, mu, driver=VERDICT):
    """The hydrostatic strategy passing most runs (ties: the lower mean speed loss)."""
    def key(s):
        g = _sel(f, chassis, driver, mu, "vsc", s)
        return (int(g["pass"].sum()), -float(g["speed_loss_kmh"].mean()))
    return max(STRATEGIES, key=key)


def comparison(f, chassis, mu, driver=VERDICT):
    """Brake ESC against the best hydrostatic strategy, both actuators dynamic: runs passed and, on the runs both
    pass, mean speed loss, energy recovered and friction-brake heat. A dict."""
    best = best_hydrostatic(f, chassis, mu, driver)
    key = ["amplitude_deg", "direction"]
    a = _sel(f, chassis, driver, mu, "vsc", best).set_index(key)
    b = _sel(f, chassis, driver, mu, "brake_esc", "none").set_index(key)
    both = a.index[(a["pass"] & b.reindex(a.index)["pass"].fillna(False)).to_numpy(bool)]
    out = dict(best=best, hyd_pass=int(a["pass"].sum()), esc_pass=int(b["pass"].sum()), runs=len(a), both=len(both))
    for tag, g in (("hyd", a.loc[both]), ("esc", b.loc[both])):
        out[f"{tag}_speed_loss"] = float(g["speed_loss_kmh"].mean()) if len(both) else float("nan")
        out[f"{tag}_recovered"] = float(g["energy_recovered_kj"].mean()) if len(both) else float("nan")
        out[f"{tag}_brake"] = float(g["brake_energy_kj"].mean()) if len(both) else float("nan")
        out[f"{tag}_mz_tyre"] = float(g["mz_tyre_peak_knm"].median()) if len(both) else float("nan")
    return out


def _analysis(f, presets, auth, closing):
    """The reading of the tables, with every number pulled from the frame (so the text follows the results)."""
    L = []
    for chassis in CHASSIS:
        p = presets[chassis]
        L.append(f"- **{chassis} chassis** (K_us {np.degrees(p['k_us_rad_per_g']):.2f} deg/g, A "
                 f"{p['a_ref_deg']:.1f} deg, first wheel lift at {p['lift_g_static']:.2f} g quasi-static):")
        for mu in MUS:
            c = comparison(f, chassis, mu)
            none = _sel(f, chassis, mu=mu, controller="none")
            every = c["hyd_pass"] == c["runs"]
            line = (f"  - mu {mu}: uncontrolled {int(none['pass'].sum())}/{len(none)}; best hydrostatic "
                    f"`{c['best']}` {c['hyd_pass']}/{c['runs']}"
                    f"{' (every run)' if every else ''}; brake ESC {c['esc_pass']}/{c['runs']}.")
            if c["both"]:
                line += (f" On the {c['both']} runs both pass: speed loss {c['hyd_speed_loss']:.1f} vs "
                         f"{c['esc_speed_loss']:.1f} km/h, energy recovered {c['hyd_recovered']:.0f} vs "
                         f"{c['esc_recovered']:.0f} kJ, friction-brake heat {c['hyd_brake']:.0f} vs "
                         f"{c['esc_brake']:.0f} kJ, peak tyre yaw moment (median) {c['hyd_mz_tyre']:.1f} vs "
                         f"{c['esc_mz_tyre']:.1f} kN m.")
            L.append(line)
        a = auth[chassis]
        L.append(f"  - Authority: one side pumping at x = 1 gives {a['one_side_knm']:.1f} kN m at SOC 0.6 "
                 f"({a['p_hp_mpa']:.1f} MPa), one side pumping and the other motoring {a['both_sides_knm']:.1f} kN m, "
                 f"against {a['esc_outer_front_knm']:.1f}-{a['esc_outer_front_no_cornering_knm']:.1f} kN m from "
                 "braking the outer front wheel.")
        cl = closing[closing.chassis == chassis]
        rows = [f"{name}: {int(g['pass'].sum())}/{len(g)}" for name, g in cl.groupby("variant", sort=False)]
        L.append("  - What closes the mu 0.9 gap (equal_opposite unless named, left-first, coast): "
                 + "; ".join(rows) + ".")
    v, w = VSCParams(), PumpMotorParams()
    worst = {c: min(STRATEGIES, key=lambda s_: int(_sel(f, c, mu=0.9, controller="vsc", strategy=s_)["pass"].sum()))
             for c in CHASSIS}
    none = {c: _sel(f, c, mu=0.9, controller="none") for c in CHASSIS}
    every = {c: [f"{k}/{st}" if st != "none" else k for k, st in configurations()
                 if k != "none" and _sel(f, c, mu=0.9, controller=k, strategy=st)["pass"].all()] for c in CHASSIS}
    slow = closing[closing.variant.str.startswith("slow")]
    dflt = closing[closing.variant.str.startswith("default")]
    esc_dyn = closing[closing.variant == "brake ESC (as modelled)"]
    esc_inst = closing[closing.variant.str.startswith("brake ESC, brakes without")]
    L += ["- Why the strategies rank as they do (measured above; the mechanisms are read from the strategies' "
          "definitions): equal_opposite and load_weighted use both sides (one pumping, one motoring: about twice "
          "the moment at the same pressure, the authority table) and keep the net longitudinal force, so the truck "
          "loses less speed than with reduce_one_side, which only pumps and so recovers the most energy; "
          f"add_opposite adds drive on the inner, unloaded wheels and is the weakest on mu 0.9 on the paper chassis "
          f"(worst there: `{worst['paper']}`; on the pickup: `{worst['pickup']}`). Brake ESC turns its correction "
          "into brake heat (`brake_energy_kj`), the hydrostatic VSC into accumulator charge "
          "(`energy_recovered_kj`).",
          f"- The chassis matters as much as the controller: uncontrolled, the paper chassis passes "
          f"{int(none['paper']['pass'].sum())}/{len(none['paper'])} on mu 0.9 and first fails at "
          f"{_first_fail(none['paper'])} deg, the pickup {int(none['pickup']['pass'].sum())}/{len(none['pickup'])}, "
          f"first failing at {_first_fail(none['pickup'])} deg (its series starts at 1.5A = "
          f"{1.5 * presets['pickup']['a_ref_deg']:.0f} deg). Controllers passing every mu 0.9 run: "
          + "; ".join(f"{c} chassis: " + (", ".join(every[c]) or "none") for c in CHASSIS) + ".",
          f"- Actuator speed moves the verdicts as much as actuator size (the table above): with the "
          f"displacement stroking 0 to full in 0.3 s (the fastest traction-pump datasheet found) instead of "
          f"{1.0 / float(w.rate_max):.1f} s, equal_opposite passes "
          + ", ".join(f"{int(g['pass'].sum())}/{len(g)} instead of {int(dflt[dflt.chassis == c]['pass'].sum())}/"
                      f"{len(dflt[dflt.chassis == c])} ({c})" for c, g in slow.groupby("chassis", sort=False))
          + " of the left-first mu 0.9 runs. The default (80 ms, 10/s) is an estimate for a servo-valve control, "
          "not a measured one (docs/model.md section 15). The brake modulator's dynamics move brake ESC the same way: "
          + ", ".join(f"{int(esc_dyn[esc_dyn.chassis == c]['pass'].sum())}/{len(esc_dyn[esc_dyn.chassis == c])} "
                      f"with them against {int(g['pass'].sum())}/{len(g)} without ({c})"
                      for c, g in esc_inst.groupby("chassis", sort=False)) + ".",
          f"- Actuator dynamics: both are dynamic (P/M displacement: {float(w.tau_actuator) * 1e3:.0f} ms lag, "
          f"{float(w.rate_max):.0f}/s rate; ESC brakes: {float(v.esc_tau) * 1e3:.0f} ms lag, "
          f"{float(v.esc_build_rate) / 1e3:.0f} kN m/s build, {float(v.esc_release_rate) / 1e3:.0f} kN m/s "
          "release); `mz_tyre_peak_knm` is the moment the longitudinal tyre forces actually put on the body, "
          "`mz_wheel_max_knm` the actuator torque figure (it includes wheel-spin inertia torque)."]
    return L


def _first_fail(g):
    """The smallest amplitude (deg) with a failing run, as text."""
    fails = g.loc[~g["pass"].astype(bool), "amplitude_deg"]
    return "none" if fails.empty else f"{fails.min():.0f}"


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


def _verdict_table(f, driver):
    L = ["| chassis | mu | controller | strategy | yaw_stable | pass | largest amplitude passing every run up to it "
         "(deg) | mean energy recovered (kJ) | mean brake energy (kJ) | mean speed loss (km/h) | median peak tyre "
         "yaw moment (kN m) | engine starts |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    g_all = f[f.driver == driver]
    for (chassis, mu, c, s), g in g_all.groupby(["chassis", "mu_road", "controller", "strategy"], sort=False):
        L.append(f"| {chassis} | {mu} | {c} | {s} | {_count(g, 'yaw_stable')} | {_count(g, 'pass')} | {_upto(g)} | "
                 f"{g['energy_recovered_kj'].mean():.1f} | {g['brake_energy_kj'].mean():.1f} | "
                 f"{g['speed_loss_kmh'].mean():.1f} | {g['mz_tyre_peak_knm'].median():.1f} | "
                 f"{int(g['engine_starts'].sum())} |")
    return L


def render_md(f: pd.DataFrame, info, presets, auth, closing, tuned=None) -> str:
    L = ["# FMVSS 126 sine with dwell: hydrostatic VSC vs brake ESC vs none, on two chassis", "",
         "Generated by `python -m hydrojax.reports.paper` (module `hydrojax.reports.fmvss126`); every number below is "
         "read from `fmvss126.csv` in this folder. Full 7-DOF truck, dt = 10 ms, float32, 80 km/h entry, start SOC "
         "0.6, engine off at the start, at the FMVSS 126 load (S6.3.2: curb + 168 kg driver, instruments and "
         "ballast; S6.3.4: + the truck outriggers). FMVSS 126 defines an ESC system by its use of brakes, so the "
         "hydrostatic VSC can *meet the sine-with-dwell performance criteria*, not *comply*.", "",
         "**Verdicts use the `coast` driver** (throttle released, as S7.9 runs the test); `hold` (the driver holds "
         "80 km/h up to the steer and keeps that throttle, our reading of the paper's condition) is a labelled "
         "variant below.", "",
         "## The two chassis", "",
         "`paper`: the paper's body (roll stiffness 30 % front, no compliance or roll steer). `pickup`: published / "
         "class-typical full-size pickup values (docs/model.md, \"Chassis presets\", gives the source of each): "
         + ", ".join(f"`{k}` = {v:g}" for k, v in PRESETS["pickup"].items()) + ".", "",
         "| chassis | maneuver mass (kg) | A (deg) | K_us (deg/g) | first wheel lift in the SIS (g) | first lift, "
         "quasi-static (g) | highest a_y in the SIS (g) |", "|---|---|---|---|---|---|---|"]
    for c in CHASSIS:
        p = presets[c]
        lift = "none" if np.isnan(p["lift_g"]) else f"{p['lift_g']:.2f}"
        L.append(f"| {c} | {p['mass_kg']:.0f} | {p['a_ref_deg']:.1f} | {np.degrees(p['k_us_rad_per_g']):.2f} | "
                 f"{lift} | {p['lift_g_static']:.2f} | {p['max_ay_g']:.2f} |")
    L += ["", "A: handwheel at 0.3 g on the least-squares line over 0.1-0.375 g of the slowly increasing steer (VSC off, "
          "13.5 deg/s at 80 km/h); K_us from the same points; the VSC reference of each chassis uses its own K_us. "
          "The series: 1.5A, 2A, ... up to the larger of 6.5A and 270 deg, capped at 300 deg, x 2 directions.", "",
          f"yaw_stable = both yaw-rate ratios (<= {fm.YAW_RATIO_1S_MAX:.2f} at COS + {fm.T_RATIO_1S:g} s, "
          f"<= {fm.YAW_RATIO_175S_MAX:.2f} at COS + {fm.T_RATIO_175S:g} s); pass = yaw_stable and, from "
          f"{fm.DISPLACEMENT_FROM_A:.0f}A up, lateral displacement >= {fm.DISPLACEMENT_HEAVY_M} m at BOS + "
          f"{fm.DISPLACEMENT_DELAY_S} s (GVWR 3629 kg > {fm.GVWR_LIGHT_KG:.0f} kg).", "",
          "## Verdicts (coast)", ""]
    L += _verdict_table(f, VERDICT)
    L += ["", "## Brake ESC against the best hydrostatic strategy (coast; both actuators dynamic)", "",
          "| chassis | mu | best hydrostatic | passes (hydrostatic / brake ESC) | runs both pass | speed loss (km/h) "
          "| energy recovered (kJ) | friction-brake heat (kJ) | peak tyre yaw moment, median (kN m) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for chassis in CHASSIS:
        for mu in MUS:
            c = comparison(f, chassis, mu)
            L.append(f"| {chassis} | {mu} | {c['best']} | {c['hyd_pass']}/{c['runs']} vs {c['esc_pass']}/{c['runs']} "
                     f"| {c['both']} | {c['hyd_speed_loss']:.1f} vs {c['esc_speed_loss']:.1f} | "
                     f"{c['hyd_recovered']:.0f} vs {c['esc_recovered']:.0f} | {c['hyd_brake']:.0f} vs "
                     f"{c['esc_brake']:.0f} | {c['hyd_mz_tyre']:.1f} vs {c['esc_mz_tyre']:.1f} |")
    L += ["", "## Analysis", ""] + _analysis(f, presets, auth, closing)
    L += ["", "## Yaw moments: what the actuators put on the body", "",
          "Median over the yaw-stable runs from 4A up (coast, mu 0.9; a spinning truck's sliding tyres make "
          "longitudinal forces of their own, so spun runs are left out): `mz_tyre_peak_knm`, the peak yaw moment of "
          "the longitudinal tyre forces on the body (through the wheel angles; it includes the steer component of "
          "every tyre's longitudinal force; low-passed at 6 Hz, first order, before the peak is taken, since a "
          "wheel lifting or touching down makes single-step jumps of its force), `mz_wheel_max_knm`, the actuator figure (wheel torques over the tyre "
          "radius; it includes the torque that spins the wheels up and down, so it can exceed the static "
          "authority), and the command peak.", "",
          "| chassis | controller | strategy | tyre yaw moment (kN m) | actuator figure (kN m) | command (kN m) |",
          "|---|---|---|---|---|---|"]
    h = _sel(f, mu=0.9)
    for chassis in CHASSIS:
        big = h[(h.chassis == chassis) & (h.amplitude_deg >= 4 * presets[chassis]["a_ref_deg"] - 1e-6)
                & h.yaw_stable]
        for (c, s), g in big.groupby(["controller", "strategy"], sort=False):
            L.append(f"| {chassis} | {c} | {s} | {g['mz_tyre_peak_knm'].median():.1f} | "
                     f"{g['mz_wheel_max_knm'].median():.1f} | {g['mz_cmd_max_knm'].median():.1f} |")
    L += ["", "Authority from the model's numbers (SOC 0.6, 55 cc/rev, gear 4.00, R = 0.39 m, T = 1.70 m): one-side "
          "reduction, both P/Ms of a side pumping at x = 1 at the 80 km/h entry speed (the machine model's torque, its "
          "losses included, through the gear); the same at 40 MPa; one side pumping and the other motoring; braking "
          "the outer front wheel within its friction circle at 0.6 g (and if it gave up all its cornering force). "
          "The paper's estimates: ~3 kN m at 17.6 MPa, 7 kN m at 40 MPa, 5-6 kN m for one braked outer front wheel "
          "(SPEC §7).", "",
          "| chassis | HP (MPa) | one side (kN m) | one side at 40 MPa | both sides | brake, outer front | "
          "brake, no cornering | Fz outer front (kN) |", "|---|---|---|---|---|---|---|---|"]
    for chassis in CHASSIS:
        a = auth[chassis]
        L.append(f"| {chassis} | {a['p_hp_mpa']:.1f} | {a['one_side_knm']:.1f} | {a['one_side_40mpa_knm']:.1f} | "
                 f"{a['both_sides_knm']:.1f} | {a['esc_outer_front_knm']:.1f} | "
                 f"{a['esc_outer_front_no_cornering_knm']:.1f} | {a['fz_outer_front_n'] / 1e3:.1f} |")
    L += ["", "What closes it (equal_opposite unless named, left-first runs, coast, mu 0.9), and what each actuator's "
          "speed is worth:", "",
          "| chassis | variant | pass | largest amplitude passing every run up to it (deg) | peak tyre yaw moment, "
          "median (kN m) |", "|---|---|---|---|---|"]
    for (chassis, name), g in closing.groupby(["chassis", "variant"], sort=False):
        L.append(f"| {chassis} | {name} | {_count(g, 'pass')} | {_upto(g)} | {g['mz_tyre_peak_knm'].median():.1f} |")
    L += ["", "## Energy (coast, mu 0.9)", ""]
    for (chassis, c, s), g in h.groupby(["chassis", "controller", "strategy"], sort=False):
        L.append(f"- {chassis}, {c} / {s}: recovered {g['energy_recovered_kj'].min():.0f}-"
                 f"{g['energy_recovered_kj'].max():.0f} kJ, friction brakes {g['brake_energy_kj'].min():.1f}-"
                 f"{g['brake_energy_kj'].max():.1f} kJ, speed loss {g['speed_loss_kmh'].min():.1f}-"
                 f"{g['speed_loss_kmh'].max():.1f} km/h, SOC at the end {g['soc_end'].min():.3f}-"
                 f"{g['soc_end'].max():.3f}, engine starts {int(g['engine_starts'].sum())}")
    if tuned is not None:
        L += ["", "## Tuned gains (coast)", "",
              f"The gains of `{TUNED_GAINS}` (`python -m hydrojax.tune sweeps/tune_vsc.toml`, tuned on the paper "
              "chassis, 2A-4A, mu 0.5-0.9, 70 and 90 km/h) against the defaults on each chassis' whole series:", "",
              "| chassis | mu | strategy | gains | pass | largest amplitude passing every run up to it (deg) | mean "
              "energy recovered (kJ) | mean speed loss (km/h) |", "|---|---|---|---|---|---|---|---|"]
        for (chassis, mu, st, which), g in tuned.groupby(["chassis", "mu_road", "strategy", "gains"], sort=False):
            L.append(f"| {chassis} | {mu} | {st} | {which} | {_count(g, 'pass')} | {_upto(g)} | "
                     f"{g['regen_kj'].mean():.0f} | {g['speed_loss_kmh'].mean():.1f} |")
    L += ["", "## Variant: the `hold` driver (the paper's reading; not a verdict)", ""]
    L += _verdict_table(f, "hold")
    for chassis in CHASSIS:
        for mu in MUS:
            L += ["", f"## Every run ({chassis} chassis, coast, mu {mu})", "", "Cell: **P** pass, s yaw-stable only, "
                  "- neither; then the yaw ratios at COS + 1 s / + 1.75 s and the lateral displacement (m). Hold "
                  "rows: `fmvss126.csv`.", ""]
            L += _run_table(_sel(f, chassis, mu=mu))
    L += ["", "Figures: `fig7.png` / `fig7_pickup.png` (yaw rate against the reference and side-slip, with and "
          "without VSC and with brake ESC, coast, mu 0.9), `fig8.png` / `fig8_pickup.png` (engine power, HP "
          "pressure, SOC, accumulator power, the four P/M torques, and the yaw moments through the hydrostatic VSC "
          "run).", ""]
    return "\n".join(L)


def figures(out_dir, dt, base, a_ref, amplitude_deg, suffix=""):
    plt = pyplot()
    labels = [("none", "none"), ("vsc", "reduce_one_side"), ("brake_esc", "none")]
    ds = [_design(base, c, s, 0.9) for c, s in labels]
    sc = sine_with_dwell(amplitude_deg, 1.0, reference_deg=a_ref)
    _, h = simulate(sc, ds, dt=dt, log_every=dt)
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
    chassis = suffix.lstrip("_") or "paper"
    ax[0].set_title(f"(a) {chassis} chassis, sine with dwell {amplitude_deg:.0f} deg, 80 km/h, coast, mu 0.9")
    ax[1].set_title("(b) side-slip")
    fig.tight_layout()
    p7 = os.path.join(out_dir, f"fig7{suffix}.png")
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
    ax[1, 1].plot(t, h["mz_wheel"][i] / 1e3, "m", lw=0.8, label="actuator figure: wheel torques / R")
    ax[1, 1].plot(t, h["mz_tyre"][i] / 1e3, "g", lw=0.8, label="yaw moment of the longitudinal tyre forces (raw)")
    ax[1, 1].plot(t, h["brake_torque"][i].sum(axis=1) / 1e3, "r--", label="friction brake torque, sum (kN m)")
    ax[1, 1].set_ylabel("kN m"); ax[1, 1].legend(fontsize=8); ax[1, 1].set_title("(d) yaw moment; brakes")
    for a in ax.flat:
        a.set_xlabel("time from the start of steer (s)")
    fig.suptitle(f"Hydrostatic VSC (reduce_one_side) in the {amplitude_deg:.0f} deg sine with dwell, {chassis} "
                 "chassis, coast (Fig. 8)")
    fig.tight_layout()
    p8 = os.path.join(out_dir, f"fig8{suffix}.png")
    save_figure(fig, p8, dpi=110)
    plt.close(fig)
    return [p7, p8]


def write(out_dir, dt):
    """Run everything and write the files; returns the info dict for run.json."""
    t0 = time.perf_counter()
    presets = identified()
    f, info = run_table(dt, presets)
    info["identify_s"] = round(time.perf_counter() - t0 - info["series_s"], 2)
    auth = {c: authority(p["design"]) for c, p in presets.items()}
    closing = closing_runs(dt, presets)
    figs = []
    for chassis, p in presets.items():
        h = _sel(f, chassis, mu=0.9, controller="vsc", strategy="reduce_one_side")
        passing = h[h["pass"]].amplitude_deg
        amp = float(passing.max()) if len(passing) else 4.0 * p["a_ref_deg"]
        figs += figures(out_dir, dt, p["design"], p["a_ref_deg"], amp, "" if chassis == "paper" else f"_{chassis}")
        info["chassis"][chassis]["figure_amplitude_deg"] = round(amp, 3)
    tuned = tuned_runs(dt, presets)
    write_atomic(os.path.join(out_dir, "fmvss126.csv"), f[COLUMNS].to_csv(index=False, float_format="%.4f"))
    write_atomic(os.path.join(out_dir, "fmvss126.md"), render_md(f, info, presets, auth, closing, tuned))
    info.update(total_s=round(time.perf_counter() - t0, 2),
                authority={c: {k: round(float(v), 4) for k, v in a.items()} for c, a in auth.items()},
                figures=[os.path.basename(p) for p in figs])
    return info
