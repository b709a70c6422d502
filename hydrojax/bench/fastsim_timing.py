"""Optional FASTSim 3.x reference timing for the benchmark.

Times NREL's FASTSim 3 (PyPI ``fastsim``, Rust core) on its own bundled
conventional vehicle ("2012_Ford_Fusion.yaml") over its bundled drive cycle
("udds.csv" by default) at the cycle's native 1 s steps, so that the
benchmark can report FASTSim's single-thread design-seconds per second in the
same process run as ours.

How: the vehicle and cycle are loaded once with ``Vehicle.from_resource`` /
``Cycle.from_resource`` (not timed). Each timed run builds a fresh
``SimDrive(veh, cyc)`` (which copies both) and calls ``run()`` (``walk()`` on
older 3.x), timed with ``time.perf_counter``; the median over ``runs`` is
reported. FASTSim's defaults are kept, including the per-step history the
bundled vehicle records (``save_interval = 1``).

This is an optional extra (``pip install -e '.[bench]'``). fastsim is
imported lazily, and this module imports neither hydrojax nor jax.
"""

from __future__ import annotations

import json
import math
import statistics
import time

VEHICLE = "2012_Ford_Fusion.yaml"  # FASTSim's bundled conventional vehicle
KWH_PER_GAL = 33.7  # EPA gasoline-equivalent, as FASTSim's label-FE uses
M_PER_MILE = 1609.344

CYCLES = ("udds", "hwfet")  # the cycles FASTSim bundles (and hydrojax ships)
_MISSING = "FASTSim is not installed: pip install -e '.[bench]' (adds fastsim)"


def available() -> bool:
    """True if fastsim can be imported."""
    try:
        import fastsim  # noqa: F401  # optional: the bench extra
    except ImportError:
        return False
    return True


def _import():
    try:
        import fastsim  # optional: the bench extra
    except ImportError as e:
        raise ImportError(_MISSING) from e
    return fastsim


def _resource(names, want: str) -> str:
    """Match 'udds' / 'udds.csv' to one of FASTSim's bundled resources."""
    names = [str(n) for n in names]
    for n in names:
        if n.lower() in (want.lower(), want.lower() + ".csv"):
            return n
    raise ValueError(f"no bundled FASTSim cycle {want!r}; have {names}")


def run(cycle: str = "udds", runs: int = 200, *, save_history: bool = True) -> dict:
    """Time FASTSim on ``cycle``; return a benchmark row (see module doc)."""
    if runs < 1:
        raise ValueError("runs must be >= 1")
    fs = _import()
    version = getattr(fs, "__version__", "?")

    # Built once, outside the timing.
    cyc_name = _resource(fs.Cycle.list_resources(), cycle)
    cyc = fs.Cycle.from_resource(cyc_name)
    veh = fs.Vehicle.from_resource(VEHICLE)
    if not save_history:
        veh.set_save_interval(None)

    t = cyc.to_dict()["time_seconds"]
    n_points = cyc.len()
    n_steps = n_points - 1  # FASTSim steps i = 1 .. len-1
    duration_s = t[-1] - t[0]
    dt_s = statistics.median(b - a for a, b in zip(t[:-1], t[1:]))

    def one():
        sd = fs.SimDrive(veh, cyc)
        (sd.run if hasattr(sd, "run") else sd.walk)()  # walk() deprecated in 3.1
        return sd

    one()  # warm-up (first-call allocations), not timed
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sd = one()
        times.append(time.perf_counter() - t0)

    # Check the last timed run really simulated the whole cycle.
    out = sd.to_dict()
    vs = out["veh"]["state"]
    if vs["i"] != n_points - 1 or not vs["cyc_met_overall"]:
        raise RuntimeError(f"FASTSim run incomplete: step {vs['i']} of {n_points - 1}")
    if save_history:
        n_hist = len(out["veh"]["history"]["speed_ach_meters_per_second"])
        if n_hist != n_points:
            raise RuntimeError(f"FASTSim history has {n_hist} points, cycle {n_points}")
    fuel_j = out["veh"]["pt_type"]["Conv"]["fc"]["state"]["energy_fuel_joules"]
    gal = fuel_j / 3.6e6 / KWH_PER_GAL
    mpg = (vs["dist_meters"] / M_PER_MILE) / gal if gal > 0 else float("nan")
    if not math.isfinite(mpg):
        raise RuntimeError(f"FASTSim gave non-finite fuel economy: {mpg}")

    med = statistics.median(times)
    row = {
        "executor": "fastsim",
        "device": f"cpu x1 (fastsim {version})",
        "cycle": cycle,
        "batch": 1,
        "dt_s": dt_s,
        "design_s_per_s": duration_s / med,
        "ns_per_design_step": med / n_steps * 1e9,
        "compile_s": None,
        "peak_rss_mb": None,
        "flops_per_step": None,
        "gflops": None,
        "fidelity": "fastsim",
        "runs": runs,
        "run_ms_median": med * 1e3,
        "run_ms_min": min(times) * 1e3,
        "run_ms_max": max(times) * 1e3,
        "fastsim_version": version,
        "vehicle": VEHICLE,
        "cycle_s": duration_s,
        "n_steps": n_steps,
        "save_history": save_history,
        "mpg": mpg,  # unadjusted, from this run's fuel energy and distance
    }
    # FASTSim's own unadjusted UDDS label figure, as a cross-check (not timed).
    if cyc_name.lower() == "udds.csv" and hasattr(fs, "get_label_fe"):
        try:
            label = json.loads(fs.get_label_fe(fs.Vehicle.from_resource(VEHICLE)).to_json())
            row["mpg_label_udds"] = label.get("lab_udds_mpgge")
        except Exception:  # cross-check only; never fail the timing for it
            pass
    return row
