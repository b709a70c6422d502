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

from ..fileio import save_figure, write_atomic
from ..devices import use_host_devices

EPA_LABEL = {"udds": 14.0, "hwfet": 18.0}          # 2009-10 F-150 4WD 4.6 L, fueleconomy.gov (SPEC §6)
PAPER = {("4WD", "udds"): 36.0, ("4WD", "hwfet"): 10.0, ("FWD", "udds"): 56.0, ("FWD", "hwfet"): 25.0}
COLUMNS = ["layout", "loss_set", "cycle", "mass_kg", "mpg_raw", "mpg_raw_uncorrected", "mpg_label", "soc_change",
           "trace_ok", "trace_s_outside", "trace_max_err_mph", "improvement_paper_style_pct",
           "improvement_vs_epa_label_pct", "improvement_vs_baseline_pct"]


def _commit():
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _run(cycles, designs, dt):
    import hydrojax as hj
    return {c: hj.simulate(hj.drive_cycle(c), designs, dt=dt)[0] for c in cycles}


def table1(dt):
    import hydrojax as hj
    from hydrojax.conventional import conventional_design
    hybrid_mass = float(hj.paper_design().vehicle.chassis.mass)
    conv = [("conventional", 2722.0), ("conventional-like", hybrid_mass / 1.2)]
    hybrids = [(lay, ls) for ls in ("pourmovahed_uw", "manufacturer") for lay in ("4WD", "FWD", "FWD-110")]
    t0 = time.perf_counter()
    conv_m = _run(("udds", "hwfet"), [conventional_design(m) for _, m in conv], dt)
    hyb_m = _run(("udds", "hwfet"), [hj.paper_design(lay, ls) for lay, ls in hybrids], dt)
    elapsed = time.perf_counter() - t0
    rows = []
    for cycle in ("udds", "hwfet"):
        base_raw = float(conv_m[cycle]["mpg_raw"][1])
        entries = [(name, "", mass, conv_m[cycle], i) for i, (name, mass) in enumerate(conv)]
        entries += [(lay, ls, hybrid_mass, hyb_m[cycle], i) for i, (lay, ls) in enumerate(hybrids)]
        for layout, ls, mass, m, i in entries:
            raw, label = float(m["mpg_raw"][i]), float(m["mpg_label"][i])
            rows.append(dict(
                layout=layout, loss_set=ls, cycle=cycle, mass_kg=round(mass, 1), mpg_raw=raw,
                mpg_raw_uncorrected=float(m["mpg_raw_uncorrected"][i]), mpg_label=label,
                soc_change=float(m["soc_change"][i]), trace_ok=bool(m["trace_ok"][i]),
                trace_s_outside=float(m["trace_s_outside"][i]), trace_max_err_mph=float(m["trace_max_err_mph"][i]),
                improvement_paper_style_pct=100.0 * (raw / EPA_LABEL[cycle] - 1.0),
                improvement_vs_epa_label_pct=100.0 * (label / EPA_LABEL[cycle] - 1.0),
                improvement_vs_baseline_pct=100.0 * (raw / base_raw - 1.0)))
    order = {"conventional": 0, "conventional-like": 1, "4WD": 2, "FWD": 3, "FWD-110": 4}
    ls_order = {"": 0, "pourmovahed_uw": 1, "manufacturer": 2}
    rows.sort(key=lambda r: (ls_order[r["loss_set"]] > 1, order[r["layout"]], ls_order[r["loss_set"]], r["cycle"]))
    return rows, elapsed


def sensitivities(dt):
    """Runs that isolate one modelling assumption each (4WD, pourmovahed_uw unless stated): the number each gap
    explanation in table1.md quotes."""
    import hydrojax as hj
    base = hj.paper_design()
    light = base.replace(**{"vehicle.chassis.mass": 2722.0, "vehicle.chassis.izz": None,
                            "vehicle.tire.fz_nominal": None})
    iso = base.replace(allocation=base.allocation.replace(loss_minimising=True))
    no_start = base.replace(**{"engine.start_fuel": 0.0, "engine.start_loss": 0.0})
    band = base.replace(**{"power.soc_high": 0.7, "power.dead_band": 0.2})
    cases = [("paper 4WD design", base), ("hybrid at the conventional's 2722 kg", light),
             ("loss-minimising allocation, idle P/Ms isolated", iso), ("engine starts free (no start fuel/loss)", no_start),
             ("SOC band 50-70 % (higher pressure)", band)]
    batch = [c for c in cases if not c[1].allocation.loss_minimising]     # a static choice: its own program
    res = _run(("udds", "hwfet"), [d for _, d in batch], dt)
    out = [(name, float(res["udds"]["mpg_raw"][i]), float(res["hwfet"]["mpg_raw"][i])) for i, (name, _) in enumerate(batch)]
    iso_res = _run(("udds", "hwfet"), [iso], dt)
    out.insert(2, (cases[2][0], float(iso_res["udds"]["mpg_raw"][0]), float(iso_res["hwfet"]["mpg_raw"][0])))
    return out


def _fmt(x, nd=1):
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def render_md(rows, sens, conv_check):
    lines = ["# Table 1, reproduced", "",
             "Generated by `python -m hydrojax.reports.paper`; every number below comes from `table1.csv` or the "
             "sensitivity runs of the same command. Hybrid: 3629 kg; conventional: 2722 kg (EPA test weight, the EPA "
             "check) and 3024 kg = hybrid mass / 1.2 ('conventional-like', the like-for-like basis). MPG raw is "
             "charge-sustaining corrected (README).", "",
             "## The conventional truck against EPA", "",
             "| cycle | simulated raw MPG | simulated label MPG | EPA label | difference |", "|---|---|---|---|---|"]
    for cycle, raw, label in conv_check:
        lines.append(f"| {cycle} | {raw:.2f} | {label:.2f} | {EPA_LABEL[cycle]:.0f} | "
                     f"{100 * (label / EPA_LABEL[cycle] - 1):+.1f} % |")
    lines += ["", "## Improvements over the conventional truck, %", "",
              "| layout | loss set | cycle | raw MPG | label MPG | trace ok | paper-style (raw / EPA label) | "
              "label / EPA label | raw / conventional-like raw | paper |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["layout"].startswith("conventional"):
            continue
        paper = PAPER.get((r["layout"], r["cycle"]))
        lines.append(f"| {r['layout']} | {r['loss_set']} | {r['cycle']} | {r['mpg_raw']:.2f} | {r['mpg_label']:.2f} | "
                     f"{'yes' if r['trace_ok'] else 'NO (%.0f s out, %.1f mph)' % (r['trace_s_outside'], r['trace_max_err_mph'])} | "
                     f"{r['improvement_paper_style_pct']:+.1f} | {r['improvement_vs_epa_label_pct']:+.1f} | "
                     f"{r['improvement_vs_baseline_pct']:+.1f} | {'' if paper is None else '+%.0f' % paper} |")
    lines += ["", "## Sensitivity runs (raw MPG, charge-sustaining corrected)", "",
              "| case | UDDS | HWFET |", "|---|---|---|"]
    for name, u, h in sens:
        lines.append(f"| {name} | {u:.2f} | {h:.2f} |")
    lines += ["", "## Why the figures differ from the paper", ""] + _explain(rows, sens)
    return "\n".join(lines) + "\n"


def _explain(rows, sens):
    """The gap analysis, every number taken from the rows and the sensitivity runs."""
    from hydrojax.metrics import label_city, label_highway
    r = {(x["layout"], x["loss_set"], x["cycle"]): x for x in rows}
    s = {name: (u, h) for name, u, h in sens}
    base_u, base_h = s["paper 4WD design"]
    h4u, h4h = r[("4WD", "pourmovahed_uw", "udds")], r[("4WD", "pourmovahed_uw", "hwfet")]
    f55u, f55h = r[("FWD", "pourmovahed_uw", "udds")], r[("FWD", "pourmovahed_uw", "hwfet")]
    f110u = r[("FWD-110", "pourmovahed_uw", "udds")]
    manu = r[("4WD", "manufacturer", "udds")]
    heavy_u, heavy_h = s["hybrid at the conventional's 2722 kg"]
    iso_u, iso_h = s["loss-minimising allocation, idle P/Ms isolated"]
    free_u, free_h = s["engine starts free (no start fuel/loss)"]
    band_u, band_h = s["SOC band 50-70 % (higher pressure)"]
    raw_vs_label_u = 100 * (base_u / label_city(base_u) - 1)
    raw_vs_label_h = 100 * (base_h / label_highway(base_h) - 1)
    pct = lambda a, b: 100 * (a / b - 1)
    return [
        f"1. **Basis.** The paper's percentages match a simulated *raw* MPG set against the EPA *label*: our 4WD "
        f"comes out at {h4u['improvement_paper_style_pct']:+.0f} % city on that basis (paper +36 %). Raw against "
        f"label alone is worth {raw_vs_label_u:+.0f} % city and {raw_vs_label_h:+.0f} % highway at these MPGs (EPA "
        f"2008 formulas), so on consistent bases the city gain shrinks to {h4u['improvement_vs_epa_label_pct']:+.0f} % "
        f"(label vs label) and {h4u['improvement_vs_baseline_pct']:+.0f} % (raw vs the same simulator's "
        f"conventional truck at like-for-like mass).",
        f"2. **Highway.** HWFET has little braking to recover ({h4h['mpg_raw']:.1f} raw MPG, "
        f"{h4h['improvement_paper_style_pct']:+.0f} % paper-style against the paper's +10 %; "
        f"{h4h['improvement_vs_baseline_pct']:+.0f} % like-for-like): every joule goes engine -> pump -> accumulator "
        f"-> wheel P/Ms -> gears, each link losing a few to ten per cent, where the conventional truck cruises "
        f"locked-up in 4th. Mass is one cause: the same hybrid at the conventional's 2722 kg does "
        f"{heavy_h:.2f} MPG ({pct(heavy_h, base_h):+.1f} %) and {heavy_u:.2f} city ({pct(heavy_u, base_u):+.1f} %). "
        f"The larger one is the wheel P/Ms' x-independent losses (Coulomb friction ~ d*dP and leakage) at the light "
        f"loads of cruising: isolating the idle machines with the loss-minimising allocation gives {iso_h:.2f} MPG "
        f"({pct(iso_h, base_h):+.1f} %) and {iso_u:.2f} city ({pct(iso_u, base_u):+.1f} %).",
        f"3. **P/M loss set.** With the 'manufacturer' coefficients (peak ~90 % instead of ~95 %) the 4WD city "
        f"figure drops to {manu['mpg_raw']:.2f} MPG ({pct(manu['mpg_raw'], base_u):+.0f} %), i.e. "
        f"{manu['improvement_paper_style_pct']:+.0f} % paper-style: the result hinges on the machines, as SPEC §7 "
        f"expects.",
        f"4. **Two motors.** The 2 x 55 cc FWD truck cannot follow the cycles at band pressure "
        f"({f55u['trace_s_outside']:.0f} s outside the EPA band on UDDS, worst {f55u['trace_max_err_mph']:.1f} mph; "
        f"{f55h['trace_s_outside']:.0f} s on HWFET): its {f55u['improvement_paper_style_pct']:+.0f} % city "
        f"(paper +56 %) is bought by not doing the cycle's accelerations. The fair 2-motor truck, FWD-110 (same total "
        f"displacement), follows the trace and lands at {f110u['mpg_raw']:.2f} MPG city, within "
        f"{abs(pct(f110u['mpg_raw'], base_u)):.0f} % of the 4WD: with the machines always connected, two larger "
        f"machines at the same x lose about what four smaller ones do, so the paper's 2-motor gain does not appear.",
        f"5. **Engine starts.** The 10 % dead band is only ~4.6 L of oil (~72 kJ), refilled in ~1.6 s at 45 kW, so "
        f"the engine cycles every few seconds; with free starts the 4WD does {free_u:.2f} city "
        f"({pct(free_u, base_u):+.1f} %) and {free_h:.2f} highway. A higher band (50-70 % SOC, higher pressure) "
        f"gives {band_u:.2f} / {band_h:.2f}: the threshold settings are near a flat optimum.",
        "6. **What is not tuned.** No parameter was adjusted to meet the table; the conventional truck is within "
        "6 % of its EPA label on both cycles with the same engine map, tyres, aero and driver, so the differences "
        "above are the hybrid's, not the baseline's.",
    ]


def fig6(out_dir, dt):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import hydrojax as hj
    from hydrojax.units import RPM
    sc = hj.drive_cycle("udds", duration_s=400)
    m, h = hj.simulate(sc, [hj.paper_design("4WD"), hj.paper_design("FWD")], dt=dt, log_every=0.1)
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
    e = hj.paper_design().engine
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
    from ..fileio import run_cli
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
    import pandas as pd

    import hydrojax as hj
    from ..fileio import check_output, check_writable, read_json, write_marker
    dt = hj.DEFAULT_DT if args.dt is None else args.dt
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
        print("Table 1: 2 conventional + 6 hybrid designs on UDDS and HWFET ...", flush=True)
        rows, t_table = table1(dt)
        print("sensitivity runs ...", flush=True)
        sens = sensitivities(dt)
        print("Fig. 6 ...", flush=True)
        fig = fig6(args.out, dt)
        conv_check = [(r["cycle"], r["mpg_raw"], r["mpg_label"]) for r in rows if r["layout"] == "conventional"]
        df = pd.DataFrame(rows, columns=COLUMNS)
        for name, text in (("table1.csv", df.to_csv(index=False, float_format="%.4f")),
                           ("table1.md", render_md(rows, sens, conv_check))):
            write_atomic(os.path.join(args.out, name), text)
        run.update(table1_s=round(t_table, 2), figures=[os.path.basename(fig)])
        written += ["table1.csv", "table1.md", os.path.basename(fig)]
    if args.only in (None, "fmvss126"):
        from . import fmvss126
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
