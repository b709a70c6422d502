"""Generate the default engine data: a fuel-rate map and a wide-open-throttle (WOT) curve for a 4.6 L gasoline V8.

Usage: ``python -m hydrojax.datagen.engine_map [--out DIR]`` rewrites ``hydrojax/data/engine/v8_4p6_fuel_map.csv``
and ``v8_4p6_wot.csv`` (or writes them under DIR). :func:`generate` returns the file texts, so a test can compare
them byte for byte with the shipped files.

No public measured map of the engine exists (SPEC §3.1), so the fuel map comes from the JRC CO2MPAS Willans model
for naturally aspirated gasoline engines:

    BMEP = (a + b*cm + c*cm^2)*PMF + (a2 + b2*cm)*PMF^2 + l + l2*cm^2        (bar)

with cm = stroke*n/30 the mean piston speed (m/s, n in rpm) and PMF the fuel mean effective pressure (bar). Given a
torque, BMEP = 4*pi*T/Vd (4-stroke); the quadratic is solved for PMF on its low root in the cancellation-free form
``PMF = 2*K / (A + sqrt(A^2 + 4*B*K))`` (K = BMEP - l - l2*cm^2, A and B the linear and quadratic factors), and the
fuel rate is ``PMF*Vd*(n/120)/LHV`` (one intake per two revolutions). The map tabulates the fuel *rate* (g/s), not
BSFC, which is infinite at zero torque.

WOT curve (our choice, documented here): the 4.6 L 2V V8 of the 1997-2003 F-150 is rated about 172 kW (231 hp) at
4750 rpm with a peak of about 397 N m (293 lb ft) near 3500 rpm. The curve below peaks at 400 N m at 3500 rpm, gives
exactly 172 kW at 4750 rpm (rated: WOT power rises monotonically to it and falls after it), and ends at 5000 rpm
(310 N m, 162 kW; the engine's maximum speed). Idle is 650 rpm (250 N m available at 500 rpm). Nodes every 250 rpm
from 500 to 5000 rpm; between nodes the code interpolates linearly.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

__all__ = ["WILLANS", "STROKE", "DISPLACEMENT", "LHV", "SPEED_RPM", "TORQUE_NM", "WOT_SPEED_RPM", "WOT_TORQUE_NM",
           "MAP_FILE", "WOT_FILE", "willans_fuel_rate", "generate", "main"]

# JRC CO2MPAS Willans coefficients, naturally aspirated gasoline (SPEC §3.1); BMEP and PMF in bar, cm in m/s.
WILLANS = dict(a=0.4851, b=0.01193, c=-0.00065, a2=-0.00385, b2=0.0, l=-2.39882, l2=-0.00286)
STROKE = 0.090          # m
DISPLACEMENT = 4.6e-3   # m^3 (swept volume Vd)
LHV = 42.9e6            # J/kg, gasoline (SPEC: 42.6-43.2 MJ/kg); the default EngineParams.lhv

# Map grid: 0-5000 rpm every 50 rpm, 0-420 N m every 5 N m (above the 400 N m WOT peak, so interpolation at WOT is
# never clamped). Bilinear interpolation on this grid reproduces the model's BSFC to ~1e-4 (measured in the tests).
SPEED_RPM = np.arange(0.0, 5000.0 + 1e-9, 50.0)
TORQUE_NM = np.arange(0.0, 420.0 + 1e-9, 5.0)

WOT_SPEED_RPM = np.arange(500.0, 5000.0 + 1e-9, 250.0)
_RATED_RPM, _RATED_W = 4750.0, 172.0e3
WOT_TORQUE_NM = np.array([250.0, 275.0, 300.0, 320.0, 337.0, 351.0, 363.0, 373.0, 381.0, 388.0, 394.0, 398.0,
                          400.0, 395.0, 387.0, 376.0, 362.0, _RATED_W / (_RATED_RPM * math.pi / 30.0), 310.0])

MAP_FILE = "v8_4p6_fuel_map.csv"
WOT_FILE = "v8_4p6_wot.csv"


def willans_fuel_rate(speed_rpm, torque_nm, coeffs=WILLANS, stroke=STROKE, displacement=DISPLACEMENT, lhv=LHV):
    """Fuel rate (g/s) of the Willans model at engine speed (rpm) and brake torque (N m), numpy float64."""
    n = np.asarray(speed_rpm, dtype=np.float64)
    t = np.asarray(torque_nm, dtype=np.float64)
    cm = stroke * n / 30.0
    lin = coeffs["a"] + coeffs["b"] * cm + coeffs["c"] * cm * cm
    quad = coeffs["a2"] + coeffs["b2"] * cm
    bmep = 4.0 * math.pi * t / displacement / 1e5                       # bar
    k = bmep - (coeffs["l"] + coeffs["l2"] * cm * cm)                   # bar
    disc = lin * lin + 4.0 * quad * k
    if np.any(disc < 0.0):
        raise ValueError("Willans model has no fuel solution at some (speed, torque): torque beyond the model's peak")
    pmf = 2.0 * k / (lin + np.sqrt(disc))                               # bar, low root of the quadratic
    return pmf * 1e5 * displacement * (n / 120.0) / lhv * 1e3          # g/s


def _map_text() -> str:
    n, t = np.meshgrid(SPEED_RPM, TORQUE_NM, indexing="ij")
    fuel = willans_fuel_rate(n, t)
    lines = ["speed_rpm,torque_Nm,fuel_g_per_s"]
    for i, s in enumerate(SPEED_RPM):
        for j, q in enumerate(TORQUE_NM):
            lines.append(f"{s:.1f},{q:.1f},{fuel[i, j]:.10e}")
    return "\n".join(lines) + "\n"


def _wot_text() -> str:
    lines = ["speed_rpm,torque_Nm"]
    lines += [f"{s:.1f},{q:.10e}" for s, q in zip(WOT_SPEED_RPM, WOT_TORQUE_NM)]
    return "\n".join(lines) + "\n"


def generate(out_dir: str | os.PathLike | None = None) -> dict[str, str]:
    """The two files' texts ``{file name: text}``; also written under ``out_dir`` when given."""
    files = {MAP_FILE: _map_text(), WOT_FILE: _wot_text()}
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        for name, text in files.items():
            with open(os.path.join(out_dir, name), "w", encoding="utf-8", newline="\n") as f:
                f.write(text)
    return files


def _package_dir() -> str:
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "engine")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hydrojax.datagen.engine_map", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=_package_dir(), help="output folder (default: the package's data/engine)")
    args = ap.parse_args(argv)
    files = generate(args.out)
    for name in files:
        print(f"wrote {os.path.join(args.out, name)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
