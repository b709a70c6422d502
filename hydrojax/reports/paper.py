"""Reproduce the paper's fuel-economy results (Table 1, Fig. 6) on every comparison basis: ``reports/paper/``.

Usage: ``python -m hydrojax.reports.paper [--out reports/paper] [--dt 0.01] [--only table1|fmvss126]``. Writes
``table1.csv``, ``table1.md`` (beside the paper's figures, with the sensitivity runs that explain each gap),
``fig6.png`` (speed and SOC, engine and accumulator power, P/M torques for 2 vs 4 motors, engine operating points on
the fuel map), the handling result of :mod:`hydrojax.reports.fmvss126` (``fmvss126.csv``, ``fmvss126.md``,
``fig7.png``, ``fig8.png``) and ``run.json``.
Definitions (SPEC §7): ``improvement_paper_style_pct`` = raw MPG / EPA label - 1; ``improvement_vs_epa_label_pct``
= label-adjusted MPG / EPA label - 1; ``improvement_vs_baseline_pct`` = raw MPG / conventional-like raw MPG - 1.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import pandas as pd                 # loaded anyway by .fmvss126

from ..control.engagement import ENGAGEMENTS
from ..conventional import conventional_design
from ..io.cycles import load_cycle
from ..design import mass_breakdown, paper_design
from ..devices import use_host_devices
from ..fileio import check_output, check_writable, pyplot, read_json, run_cli, save_figure, write_atomic, write_marker
from ..metrics import combined, label_city, label_highway
from ..scenarios import drive_cycle
from ..simulate import DEFAULT_DT, simulate
from ..units import RPM
from . import fmvss126

EPA_LABEL = {"udds": 14.0, "hwfet": 18.0}          # 2009-10 F-150 4WD 4.6 L, fueleconomy.gov (SPEC §6)
PAPER = {("4WD", "udds"): 36.0, ("4WD", "hwfet"): 10.0, ("FWD", "udds"): 56.0, ("FWD", "hwfet"): 25.0}
PAPER_MASS_KG = 3629.0                              # the paper's 8,000 lb GVW, its test mass for every case
COLUMNS = ["layout", "loss_set", "engagement", "basis", "cycle", "mass_kg", "mpg_raw", "mpg_raw_uncorrected",
           "mpg_label", "soc_change", "trace_ok", "trace_s_outside", "trace_max_err_mph", "trace_longest_excursion_s",
           "trace_s_excused", "improvement_paper_style_pct", "improvement_vs_epa_label_pct", "improvement_vs_baseline_pct",
           "pm_loss_kj", "pm_viscous_kj", "pm_coulomb_kj", "pm_leakage_kj", "pm_compressibility_kj",
           "pm_churning_kj", "engagements", "engine_starts", "fuel_energy_kj", "engine_audit_residual_pct",
           "audit_residual_pct"]
MECHANISMS = ("viscous", "coulomb", "leakage", "compressibility", "churning")
# OpenHydraulics (modelica-3rdparty/OpenHydraulics, Components/MotorsPumps/*Pump.mo) defaults Cv = 60000 with the
# displacement per revolution (Basic/BaseClasses/PartialPumpMotor.mo: tau = D*dp/(2 pi)); hydrojax's Cv multiplies
# d = D/(2 pi), so the same drag is Cv = 2 pi * 60000
OPENHYDRAULICS_CV = 2.0 * np.pi * 60000.0
CV_LOW = "always, Cv 6.0e4 (0.4x the UW set's 1.53e5)"
CV_OH = "always, Cv 3.77e5 (OpenHydraulics' default 60000 per-revolution, 2.5x the UW set)"


def _commit():
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _run(cycles, designs, dt):
    return {c: simulate(drive_cycle(c), designs, dt=dt)[0] for c in cycles}


def _engagements():
    return ENGAGEMENTS


def hybrid_cases():
    """(layout, loss set, engagement, basis, design): every layout and loss set in every engagement mode at the
    design's derived test mass, and the paper basis (the paper's mode, always, at its 3629 kg)."""
    out = []
    for ls in ("pourmovahed_uw", "manufacturer"):
        for lay in ("4WD", "FWD", "FWD-110"):
            d = paper_design(lay, ls)
            for k, name in enumerate(_engagements()):
                out.append((lay, ls, name, "derived mass",
                            d.replace(**{"allocation.engagement": float(k), "vehicle.chassis.mass": None,
                                         "vehicle.chassis.maneuver_mass": None,
                                         "vehicle.chassis.izz": None})))
            out.append((lay, ls, "always", "paper (3629 kg)",
                        d.replace(**{"vehicle.chassis.mass": PAPER_MASS_KG, "vehicle.chassis.maneuver_mass": None,
                                         "vehicle.chassis.izz": None})))
    return out


def _row(layout, ls, engagement, basis, cycle, mass, m, i, base_raw):
    raw, label = float(m["mpg_raw"][i]), float(m["mpg_label"][i])
    g = lambda k: float(m[k][i])
    return dict(
        layout=layout, loss_set=ls, engagement=engagement, basis=basis, cycle=cycle, mass_kg=round(mass, 1),
        mpg_raw=raw, mpg_raw_uncorrected=g("mpg_raw_uncorrected"), mpg_label=label, soc_change=g("soc_change"),
        trace_ok=bool(m["trace_ok"][i]), trace_s_outside=g("trace_s_outside"), trace_max_err_mph=g("trace_max_err_mph"),
        trace_longest_excursion_s=g("trace_longest_excursion_s"), trace_s_excused=g("trace_s_excused"),
        improvement_paper_style_pct=100.0 * (raw / EPA_LABEL[cycle] - 1.0),
        improvement_vs_epa_label_pct=100.0 * (label / EPA_LABEL[cycle] - 1.0),
        improvement_vs_baseline_pct=100.0 * (raw / base_raw - 1.0),
        pm_loss_kj=g("audit_pm_loss_kj"), **{f"pm_{k}_kj": g(f"audit_pm_{k}_kj") for k in MECHANISMS},
        engagements=g("engagements"), engine_starts=g("engine_starts"), fuel_energy_kj=g("fuel_energy_kj"),
        engine_audit_residual_pct=g("engine_audit_residual_pct"), audit_residual_pct=g("audit_residual_pct"))


def table1(dt):
    """Every row of table1.csv: the stock truck (its 2722 kg EPA test weight, and the paper-basis like-for-like mass
    3629/1.2), each hybrid case of :func:`hybrid_cases`."""
    conv = [("conventional", 2722.0), ("conventional-like", PAPER_MASS_KG / 1.2)]
    cases = hybrid_cases()
    t0 = time.perf_counter()
    conv_m = _run(("udds", "hwfet"), [conventional_design(m) for _, m in conv], dt)
    hyb_m = _run(("udds", "hwfet"), [c[-1] for c in cases], dt)
    elapsed = time.perf_counter() - t0
    rows = []
    for cycle in ("udds", "hwfet"):
        stock = float(conv_m[cycle]["mpg_raw"][0])
        like = float(conv_m[cycle]["mpg_raw"][1])
        for i, (name, mass) in enumerate(conv):
            rows.append(_row(name, "", "", "EPA test weight" if i == 0 else "paper / 1.2", cycle, mass, conv_m[cycle],
                             i, stock if i == 0 else like))
        for i, (lay, ls, eng, basis, d) in enumerate(cases):
            base = like if basis.startswith("paper") else stock      # each basis against its own stock truck
            rows.append(_row(lay, ls, eng, basis, cycle, float(d.get("vehicle.chassis.mass")), hyb_m[cycle], i,
                             base))
    return rows, elapsed


def sensitivities(dt):
    """One driving coefficient at a time around the 4WD pourmovahed_uw truck at its derived mass: the sensitivity
    rows table1.md quotes. ``(name, design)`` pairs, run in one batch."""
    base = paper_design()
    cases = [(f"engagement {name}", base.replace(**{"allocation.engagement": float(k), "vehicle.chassis.mass": None,
                                                   "vehicle.chassis.maneuver_mass": None,
                                         "vehicle.chassis.izz": None}))
             for k, name in enumerate(_engagements())]
    cases += [(CV_LOW, base.replace(**{"wheel_pm.c_v": 6.0e4, "pump.c_v": 6.0e4})),
              (CV_OH, base.replace(**{"wheel_pm.c_v": OPENHYDRAULICS_CV, "pump.c_v": OPENHYDRAULICS_CV})),
              ("always, at the paper's 3629 kg", base.replace(**{"vehicle.chassis.mass": PAPER_MASS_KG,
                                                                 "vehicle.chassis.maneuver_mass": None,
                                         "vehicle.chassis.izz": None})),
              ("always, start fuel 0.5 g", base.replace(**{"engine.start_fuel": 0.5e-3})),
              ("always, start fuel 1 g", base.replace(**{"engine.start_fuel": 1.0e-3})),
              ("always, SOC band 50-70 % (higher pressure)", base.replace(**{"power.soc_high": 0.7,
                                                                            "power.dead_band": 0.2}))]
    res = _run(("udds", "hwfet"), [d for _, d in cases], dt)
    out = []
    for i, (name, d) in enumerate(cases):
        u, h = res["udds"], res["hwfet"]
        out.append(dict(case=name, mass_kg=float(d.get("vehicle.chassis.mass")), udds=float(u["mpg_raw"][i]),
                        hwfet=float(h["mpg_raw"][i]), combined_label=float(_combined_label(u, h, i)),
                        start_fuel_g=1e3 * float(d.get("engine.start_fuel"))))
    return out


def _combined_label(u, h, i):
    return combined(float(u["mpg_label"][i]), float(h["mpg_label"][i]))


def _fmt(x, nd=1):
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def _trace(r):
    behind = f" ({r['trace_s_excused']:.0f} s behind at full pedal)" if r["trace_s_excused"] >= 0.5 else ""
    return ("yes" + behind if r["trace_ok"]
            else f"NO ({r['trace_longest_excursion_s']:.1f} s excursion, {r['trace_max_err_mph']:.1f} mph)")


def render_md(rows, sens, conv_check, masses):
    r = {(x["layout"], x["loss_set"], x["engagement"], x["basis"], x["cycle"]): x for x in rows}
    stock = {x["cycle"]: x for x in rows if x["layout"] == "conventional"}
    stock_comb = combined(stock["udds"]["mpg_label"], stock["hwfet"]["mpg_label"])
    lines = ["# Table 1, reproduced", "",
             "Generated by `python -m hydrojax.reports.paper`; every number below comes from `table1.csv` or the "
             "sensitivity runs of the same command. Two bases. **Derived mass** (the headline): each hybrid at its "
             "own EPA equivalent test weight from the mass model (docs/model.md section 20, 'Mass model'), against "
             "the stock truck at its 2722 kg (6,000 lb) test weight. **Paper basis**: the paper's 3629 kg for every "
             "hybrid in the paper's engagement mode (always), against the stock truck at 3629/1.2 = 3024 kg "
             "('conventional-like'). MPG raw is charge-sustaining corrected; the trace rule is EPA's (each excursion "
             "< 2 s; README). Engagement modes: docs/model.md section 14.", "",
             "## The conventional truck against EPA", "",
             "| cycle | simulated raw MPG | simulated label MPG | EPA label | difference |", "|---|---|---|---|---|"]
    for cycle, raw, label in conv_check:
        lines.append(f"| {cycle} | {raw:.2f} | {label:.2f} | {EPA_LABEL[cycle]:.0f} | "
                     f"{100 * (label / EPA_LABEL[cycle] - 1):+.1f} % |")
    lines += ["", f"Stock truck combined label MPG (55/45): {stock_comb:.2f}.", "",
              "## Mass (derived, kg)", "", "| truck | curb | EPA test weight (ETW) | FMVSS 126 load |",
              "|---|---|---|---|"]
    for name, b in masses:
        lines.append(f"| {name} | {b['curb']:.1f} | {b['etw']:.1f} | {b['fmvss126_load']:.1f} |")
    lines += ["", "## Table 1 per engagement mode, derived mass", "",
              "| layout | loss set | engagement | mass kg | UDDS raw | HWFET raw | combined label | vs stock combined | "
              "UDDS trace | HWFET trace | paper-style UDDS / HWFET | paper |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for ls in ("pourmovahed_uw", "manufacturer"):
        for lay in ("4WD", "FWD", "FWD-110"):
            for eng in _engagements():
                u, h = r[(lay, ls, eng, "derived mass", "udds")], r[(lay, ls, eng, "derived mass", "hwfet")]
                comb = combined(u["mpg_label"], h["mpg_label"])
                pu, ph = PAPER.get((lay, "udds")), PAPER.get((lay, "hwfet"))
                lines.append(f"| {lay} | {ls} | {eng} | {u['mass_kg']:.0f} | {u['mpg_raw']:.2f} | {h['mpg_raw']:.2f} | "
                             f"{comb:.2f} | {100 * (comb / stock_comb - 1):+.1f} % | {_trace(u)} | {_trace(h)} | "
                             f"{u['improvement_paper_style_pct']:+.0f} / {h['improvement_paper_style_pct']:+.0f} | "
                             f"{'' if pu is None else '+%.0f / +%.0f' % (pu, ph)} |")
    lines += ["", "## Paper basis (3629 kg, always engaged)", "",
              "| layout | loss set | cycle | raw MPG | label MPG | trace ok | paper-style (raw / EPA label) | "
              "label / EPA label | raw / conventional-like raw | paper |", "|---|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        if x["basis"] != "paper (3629 kg)":
            continue
        paper = PAPER.get((x["layout"], x["cycle"]))
        lines.append(f"| {x['layout']} | {x['loss_set']} | {x['cycle']} | {x['mpg_raw']:.2f} | {x['mpg_label']:.2f} | "
                     f"{_trace(x)} | {x['improvement_paper_style_pct']:+.1f} | {x['improvement_vs_epa_label_pct']:+.1f} | "
                     f"{x['improvement_vs_baseline_pct']:+.1f} | {'' if paper is None else '+%.0f' % paper} |")
    lines += ["", "## Where the wheel machines' energy goes (4WD, pourmovahed_uw, derived mass), kJ", "",
              "| cycle | engagement | P/M loss | viscous | Coulomb | leakage | compressibility | churning | viscous share "
              "| engagements | fuel energy |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for cycle in ("udds", "hwfet"):
        for eng in _engagements():
            x = r[("4WD", "pourmovahed_uw", eng, "derived mass", cycle)]
            lines.append(f"| {cycle} | {eng} | {x['pm_loss_kj']:.0f} | " + " | ".join(
                f"{x[f'pm_{k}_kj']:.0f}" for k in MECHANISMS) + f" | {100 * x['pm_viscous_kj'] / x['pm_loss_kj']:.1f} % "
                f"| {x['engagements']:.0f} | {x['fuel_energy_kj']:.0f} |")
    lines += ["", "## Sensitivity rows (4WD, pourmovahed_uw; one coefficient at a time; raw MPG)", "",
              "| case | mass kg | UDDS | HWFET | combined label | vs stock combined |", "|---|---|---|---|---|---|"]
    for x in sens:
        lines.append(f"| {x['case']} | {x['mass_kg']:.0f} | {x['udds']:.2f} | {x['hwfet']:.2f} | "
                     f"{x['combined_label']:.2f} | {100 * (x['combined_label'] / stock_comb - 1):+.1f} % |")
    worst = max(abs(x["engine_audit_residual_pct"]) for x in rows if np.isfinite(x["engine_audit_residual_pct"]))
    worst_all = max(abs(x["audit_residual_pct"]) for x in rows)
    lines += ["", f"Audit: the largest engine residual (fuel counted vs the map integrated independently plus start "
              f"fuel) over every row is {worst:.2g} %, the largest whole-truck residual {worst_all:.2g} % of fuel "
              f"energy.", "", "## Why the figures differ from the paper", ""] + _explain(rows, sens, stock_comb)
    return "\n".join(lines) + "\n"


def _explain(rows, sens, stock_comb):
    """The gap analysis, every number taken from the rows and the sensitivity runs."""
    r = {(x["layout"], x["loss_set"], x["engagement"], x["basis"], x["cycle"]): x for x in rows}
    s = {x["case"]: x for x in sens}
    pct = lambda a, b: 100 * (a / b - 1)
    d = lambda lay, eng, cyc, ls="pourmovahed_uw": r[(lay, ls, eng, "derived mass", cyc)]
    pb = lambda lay, cyc, ls="pourmovahed_uw": r[(lay, ls, "always", "paper (3629 kg)", cyc)]
    comb = lambda lay, eng, ls="pourmovahed_uw": combined(d(lay, eng, "udds", ls)["mpg_label"],
                                                          d(lay, eng, "hwfet", ls)["mpg_label"])
    stock_h = next(x for x in rows if x["layout"] == "conventional" and x["cycle"] == "hwfet")
    stock_u = next(x for x in rows if x["layout"] == "conventional" and x["cycle"] == "udds")
    a_u, a_h = d("4WD", "always", "udds"), d("4WD", "always", "hwfet")
    best = max(_engagements(), key=lambda e: comb("4WD", e))
    b_u, b_h = d("4WD", best, "udds"), d("4WD", best, "hwfet")
    visc_h = 100 * a_h["pm_viscous_kj"] / a_h["pm_loss_kj"]
    visc_u = 100 * a_u["pm_viscous_kj"] / a_u["pm_loss_kj"]
    leak_u = 100 * a_u["pm_leakage_kj"] / a_u["pm_loss_kj"]
    cv, cv_oh = s[CV_LOW], s[CV_OH]
    heavy = s["always, at the paper's 3629 kg"]
    base = s["engagement always"]
    sf05, sf1 = s["always, start fuel 0.5 g"], s["always, start fuel 1 g"]
    cyc = load_cycle("udds")
    speeds, udds_s = np.asarray(cyc[2]), float(np.asarray(cyc[1])[-1])
    standstill = 100.0 * float(np.mean(speeds < 0.01))
    raw_vs_label_u = 100 * (pb("4WD", "udds")["mpg_raw"] / label_city(pb("4WD", "udds")["mpg_raw"]) - 1)
    raw_vs_label_h = 100 * (pb("4WD", "hwfet")["mpg_raw"] / label_highway(pb("4WD", "hwfet")["mpg_raw"]) - 1)
    f55u, f55h, f110u = d("FWD", best, "udds"), d("FWD", best, "hwfet"), d("FWD-110", best, "udds")
    manu = comb("4WD", best, "manufacturer")
    beats = [f"{lay} {ls} {e}" for ls in ("pourmovahed_uw", "manufacturer") for lay in ("4WD", "FWD", "FWD-110")
             for e in _engagements() if comb(lay, e, ls) > stock_comb
             and d(lay, e, "udds", ls)["trace_ok"] and d(lay, e, "hwfet", ls)["trace_ok"]]
    return [
        f"1. **Basis.** The paper's percentages match a simulated *raw* MPG set against the EPA *label*: on the paper "
        f"basis our 4WD comes out at {pb('4WD', 'udds')['improvement_paper_style_pct']:+.0f} % city (paper +36 %). "
        f"Raw against label alone is worth {raw_vs_label_u:+.0f} % city and {raw_vs_label_h:+.0f} % highway at these "
        f"MPGs (EPA 2008 formulas); label against label the same truck is "
        f"{pb('4WD', 'udds')['improvement_vs_epa_label_pct']:+.0f} % city.",
        f"2. **Where the highway energy goes.** With every machine always engaged (the paper), the four wheel P/Ms lose "
        f"{a_h['pm_loss_kj']:.0f} kJ on HWFET at the derived mass, {100 * a_h['pm_loss_kj'] / a_h['fuel_energy_kj']:.1f} % "
        f"of the fuel energy, and **{visc_h:.0f} % of it is viscous drag** (Cv*d*mu*omega^2 of machines spinning with "
        f"their wheels whether they carry torque or not); Coulomb friction and leakage are "
        f"{100 * a_h['pm_coulomb_kj'] / a_h['pm_loss_kj']:.0f} % and {100 * a_h['pm_leakage_kj'] / a_h['pm_loss_kj']:.0f} %. "
        f"On UDDS viscous drag is {visc_u:.0f} % and leakage {leak_u:.0f} % (the trace stands still "
        f"{standstill:.0f} % of its seconds, where connected machines leak). Taking idle machines off their wheels: the "
        f"best mode for the 4WD, {best}, loses {b_h['pm_loss_kj']:.0f} kJ on HWFET and does {b_h['mpg_raw']:.2f} raw "
        f"MPG against {a_h['mpg_raw']:.2f} always engaged ({pct(b_h['mpg_raw'], a_h['mpg_raw']):+.1f} %), and "
        f"{b_u['mpg_raw']:.2f} against {a_u['mpg_raw']:.2f} city ({pct(b_u['mpg_raw'], a_u['mpg_raw']):+.1f} %).",
        f"3. **Against the stock truck.** At derived masses, the stock truck does {stock_u['mpg_raw']:.2f} / "
        f"{stock_h['mpg_raw']:.2f} raw and {stock_comb:.2f} combined label MPG. The 4WD hybrid in its best mode does "
        f"{comb('4WD', best):.2f} combined ({pct(comb('4WD', best), stock_comb):+.1f} %), "
        f"{pct(b_u['mpg_raw'], stock_u['mpg_raw']):+.1f} % city and {pct(b_h['mpg_raw'], stock_h['mpg_raw']):+.1f} % "
        f"highway: the city gain is regeneration; on the highway the engine -> pump -> accumulator -> wheel P/M -> gear "
        f"chain still loses more than a locked-up automatic in 4th. Cases that beat the stock truck on combined label "
        f"MPG and follow both traces: {', '.join(beats) if beats else 'none'}.",
        f"4. **Mass.** The 4WD truck's derived test weight is {base['mass_kg']:.0f} kg; at the paper's 3629 kg the "
        f"same truck does {heavy['udds']:.2f} / {heavy['hwfet']:.2f} against {base['udds']:.2f} / {base['hwfet']:.2f} "
        f"({pct(heavy['combined_label'], base['combined_label']):+.1f} % combined).",
        f"5. **One coefficient decides much.** The viscous coefficient Cv (UW set 1.53e5) scales the dominant loss. "
        f"At 0.4x (6.0e4) the always-engaged 4WD does {cv['udds']:.2f} / {cv['hwfet']:.2f} "
        f"({pct(cv['combined_label'], base['combined_label']):+.1f} % combined); at the OpenHydraulics library's "
        f"default, which is 60000 against a per-revolution displacement and so 3.77e5 in this model's d = D/(2 pi) "
        f"convention (2.5x the UW set, not 0.4x as a bare comparison of the numbers suggests), it does "
        f"{cv_oh['udds']:.2f} / {cv_oh['hwfet']:.2f} ({pct(cv_oh['combined_label'], base['combined_label']):+.1f} %). "
        f"Neither library value is a measurement of this machine. With the "
        f"'manufacturer' loss set (peak ~90 %) the 4WD in mode {best} does {manu:.2f} combined "
        f"({pct(manu, stock_comb):+.1f} % against the stock truck).",
        f"6. **Two motors.** In mode {best}, the 2 x 55 cc FWD truck's UDDS trace: {_trace(f55u)}; HWFET: "
        f"{_trace(f55h)} (the rule excuses a truck below the band at full pedal); it does {f55u['mpg_raw']:.2f} "
        f"city; the time it spends behind the trace at full pedal is its cost (its 0-60 time is not in this table: the "
        f"sweep reports `accel.t_0_60_s` per design). "
        f"FWD-110 (same total displacement as the 4WD) does {f110u['mpg_raw']:.2f} city.",
        f"7. **Engine starts.** Start fuel 0.5 / 1 / 3 g (the default, Argonne's warm-restart equivalent) per start: "
        f"{sf05['udds']:.2f} / {sf1['udds']:.2f} / {base['udds']:.2f} city MPG ({a_u['engine_starts']:.0f} starts on "
        f"UDDS always engaged, one every {udds_s / max(a_u['engine_starts'], 1.0):.0f} s): with a 10 % SOC dead band "
        f"the engine cycles often, and what a start costs moves the city answer as much as the engagement mode.",
        "8. **What is not tuned.** No parameter was adjusted to meet the table; the conventional truck is checked "
        "against its EPA label above with the same engine map, tyres, aero and driver.",
    ]


def fig6(out_dir, dt):
    plt = pyplot()
    sc = drive_cycle("udds", duration_s=400)
    m, h = simulate(sc, [paper_design("4WD"), paper_design("FWD")], dt=dt, log_every=0.1)
    t = h["time_s"]
    fig, ax = plt.subplots(2, 2, figsize=(13, 8))
    a = ax[0, 0]
    a.plot(t, h["speed"][0] * 3.6, "k", lw=1, label="speed (km/h)")
    a2 = a.twinx()
    a2.plot(t, 100 * h["soc"][0], "b", lw=1, label="SOC (%)")
    a2.axhspan(30, 40, color="b", alpha=0.08)
    a.set_xlabel("time (s)"); a.set_ylabel("speed (km/h)"); a2.set_ylabel("SOC (%)", color="b")
    a.set_title("(a) speed and accumulator SOC, 4WD (band 30-40 % shaded)")
    a = ax[0, 1]
    a.plot(t, h["engine_power"][0] / 1e3, "r", lw=1, label="engine P_e")
    a.plot(t, h["acc_power"][0] / 1e3, "b", lw=0.8, label="accumulator P_acc (> 0 charging)")
    a.set_xlabel("time (s)"); a.set_ylabel("power (kW)"); a.legend(); a.set_title("(b) engine and accumulator power, 4WD")
    a = ax[1, 0]
    a.plot(t, h["pm_torque"][0][:, 0], "g", lw=0.8, label="4WD front P/M")
    a.plot(t, h["pm_torque"][0][:, 1], "c", lw=0.8, label="4WD rear P/M")
    a.plot(t, h["pm_torque"][1][:, 0], "m", lw=0.8, label="FWD front P/M")
    a.set_xlabel("time (s)"); a.set_ylabel("P/M shaft torque (N m)"); a.legend()
    a.set_title("(c) wheel P/M torques, 2 vs 4 motors")
    a = ax[1, 1]
    e = paper_design().engine
    w = e.fuel_map.axis(0); tq = e.fuel_map.axis(1)
    W, T = np.meshgrid(w, tq, indexing="ij")
    with np.errstate(divide="ignore", invalid="ignore"):
        bsfc = np.asarray(e.fuel_map.values) / (W * T) * 3.6e9
    cs = a.contour(W / RPM, T, np.where(T > 20, bsfc, np.nan), levels=[250, 260, 280, 300, 350, 400, 500], colors="0.6",
                   linewidths=0.7)
    a.clabel(cs, fmt="%d", fontsize=7)
    a.plot(e.wot.axis(0) / RPM, np.asarray(e.wot.values), "k", lw=1.2, label="WOT")
    a.plot(np.asarray(e.line_speed.values) / RPM, np.asarray(e.line_torque.values), "g--", lw=1, label="min-BSFC line")
    on = h["engine_on"][0] > 0.5
    a.plot(h["engine_speed"][0][on] / RPM, h["engine_torque"][0][on], "r.", ms=2, label="operating points")
    a.set_xlabel("engine speed (rpm)"); a.set_ylabel("torque (N m)"); a.legend(fontsize=8)
    a.set_title("(d) engine operating points on its BSFC map (g/kWh)")
    fig.tight_layout()
    path = os.path.join(out_dir, "fig6.png")
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    use_host_devices()            # split each batch over the CPU cores (before JAX starts)
    return run_cli("hydrojax.reports.paper", _main, argv)


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.reports.paper", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join("reports", "paper"))
    ap.add_argument("--dt", type=float, default=None, help="step (s); default hydrojax.DEFAULT_DT")
    ap.add_argument("--only", choices=("table1", "fmvss126"), default=None,
                    help="write only the fuel-economy part (table1, fig6) or only the handling part (fmvss126, "
                         "fig7, fig8); default both")
    args = ap.parse_args(argv)
    dt = DEFAULT_DT if args.dt is None else args.dt
    check_output(args.out)              # it overwrites its files: never in a folder hydrojax did not write
    check_writable(args.out)
    os.makedirs(args.out, exist_ok=True)
    write_marker(args.out, "hydrojax.reports.paper")
    t0 = time.perf_counter()
    run_path = os.path.join(args.out, "run.json")
    run = read_json(run_path) if os.path.exists(run_path) else {}
    run = run if isinstance(run, dict) else {}          # an unreadable one of ours is rewritten
    run.update(commit=_commit(), dt_s=dt)
    written = []
    if args.only in (None, "table1"):
        print("Table 1: 2 conventional + 30 hybrid cases on UDDS and HWFET ...", flush=True)
        rows, t_table = table1(dt)
        print("sensitivity runs ...", flush=True)
        sens = sensitivities(dt)
        print("Fig. 6 ...", flush=True)
        fig = fig6(args.out, dt)
        conv_check = [(r["cycle"], r["mpg_raw"], r["mpg_label"]) for r in rows if r["layout"] == "conventional"]
        masses = [(f"{lay}, {eng}", mass_breakdown(paper_design(lay).replace(**{"allocation.engagement": float(k)})))
                  for lay in ("4WD", "FWD", "FWD-110") for k, eng in ((0, "no clutches"), (2, "clutches"))]
        df = pd.DataFrame(rows, columns=COLUMNS)
        for name, text in (("table1.csv", df.to_csv(index=False, float_format="%.4f")),
                           ("table1.md", render_md(rows, sens, conv_check, masses))):
            write_atomic(os.path.join(args.out, name), text)
        run.update(table1_s=round(t_table, 2), figures=[os.path.basename(fig)])
        written += ["table1.csv", "table1.md", os.path.basename(fig)]
    if args.only in (None, "fmvss126"):
        print("FMVSS 126: slowly increasing steer, then the sine-with-dwell series ...", flush=True)
        info = fmvss126.write(args.out, dt)
        run["fmvss126"] = info
        written += ["fmvss126.csv", "fmvss126.md"] + info["figures"]
    run["total_s"] = round(time.perf_counter() - t0, 2)
    write_atomic(run_path, json.dumps(run, indent=1))
    print(f"wrote {', '.join(written)}, run.json in {args.out} ({run['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
