"""The ``Design`` pytree: every component's and controller's parameters for one truck, the paper's defaults, dotted-path
access, derived defaults resolved in one place, the parameter table and the cross-parameter rules (SPEC §6, §9).

A design is a pytree of floats: sizes, thresholds, gains, vehicle data and the drive layout (two 0/1 leaves, so 4WD
and FWD designs share one compiled program). Static settings (grids, names, model choices) are not leaves.

Derived defaults (yaw inertia, tyre nominal load, reservoir volume, P/M rated speeds) are ``None`` until
:func:`resolve` computes them from their parents, so a design whose mass or accumulator is changed by
``replace`` and then resolved gets derived values that follow. A value set explicitly is kept.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import vehicle as veh
from .components import chassis as ch
from .components import engine as eng
from .components import engine_map
from .components import gas_accumulator as gas
from .components import line as ln
from .components import mass as ms
from .components import pump_motor as pm
from .components import tire as ty
from .control.allocation import AllocationParams
from .control.driver import DriverParams
from .control.power_management import PowerManagementParams
from .control.vsc import VSCParams
from .io import pump_motor_maps
from .io.cycles import SHIPPED_CYCLES, load_cycle
from .io.engine_maps import load_maps
from .io.tires import TIRE_FILE, read_json, read_tir
from .params import get_path, param, param_rows, pytree_dataclass, replace_paths
from .units import CC, MPA

__all__ = ["Design", "LayoutParams", "HydraulicsParams", "LAYOUTS", "LOSS_SETS", "paper_design", "from_values",
           "resolve", "mass_breakdown", "parameters", "check_rules", "stack_designs", "unstack_designs", "batch_size",
           "engine_from_files", "tire_from_file", "loss_table_from_file"]

LAYOUTS = ("4WD", "FWD", "FWD-110")
LOSS_SETS = tuple(sorted(pm.LOSS_SETS))


@pytree_dataclass
class LayoutParams:
    """Which axles carry wheel pump/motors (1.0) or roll free (0.0)."""
    front_driven: float = param(1.0, "-", 0.0, 1.0, "1 if the front wheels have pump/motors, 0 if they roll free")
    rear_driven: float = param(1.0, "-", 0.0, 1.0, "1 if the rear wheels have pump/motors, 0 if they roll free")


@pytree_dataclass
class HydraulicsParams:
    """System-level hydraulic settings (the oil inventory and the reservoir sizing rule)."""
    reservoir_p_limit: float = param(2.0 * MPA, "Pa", 0.5 * MPA, 10.0 * MPA,
                                     "highest reservoir pressure the derived reservoir volume allows (all the "
                                     "swing in the reservoir, isothermal)")
    oil_margin: float = param(0.10, "-", 0.0, 1.0,
                              "oil kept in the reservoir when the HP accumulator is at SOC 1, as a fraction of the "
                              "HP swing (against cavitation and a gas colder than the wall)")
    vessel_composite: float = param(0.0, "-", 0.0, 1.0,
                                    "accumulator and reservoir shells: 0 steel, 1 carbon composite (the mass model "
                                    "blends linearly between them)")
    accessory_motor_efficiency: float = param(0.85, "-", 0.5, 1.0,
                                              "overall efficiency of the hydraulic motor that drives the accessories "
                                              "while the engine is off (estimate: a small fixed-displacement gear "
                                              "motor, 0.80-0.90)")


def _default_wheel_pm():
    return pm.pump_motor_params("pourmovahed_uw")


def _default_pump():
    return pm.pump_motor_params("pourmovahed_uw", displacement=125.0 * CC)


def engine_from_files(fuel_map=None, wot=None) -> eng.EngineParams:
    """The engine of the shipped V8 maps, or of a user's CSV maps (paths, :mod:`hydrojax.io.engine_maps`; the
    engine is then named after the fuel map's file)."""
    table, curve, name = load_maps(fuel_map, wot)
    return engine_map.engine_params(table, curve, **({} if name is None else {"name": name}))


def tire_from_file(path=None, **overrides) -> ty.TireParams:
    """The tyre of a PAC2002 coefficient JSON (a ``.json`` path; None: the shipped one) or tyre property file (any
    other path, ``.tir``), read by :mod:`hydrojax.io.tires` and checked against the parameter ranges; ``overrides``
    replace fields by name (``mu_road=0.5``)."""
    if path is None or str(path).lower().endswith(".json"):
        return ty.tire_params_from_values(read_json(path), str(path or TIRE_FILE), **overrides)
    return ty.tire_params_from_values(read_tir(path), str(path), **overrides)


def loss_table_from_file(path=None) -> pm.LossTable:
    """A pump/motor loss table: the shipped 55 cc/rev table (None) or a supplier's efficiency or loss map (a CSV path,
    :mod:`hydrojax.io.pump_motor_maps`), for ``pump_motor_params(loss_model="table", table=...)``; scaled to each
    machine's displacement as the model runs."""
    grid = pump_motor_maps.load_loss_table() if path is None else pump_motor_maps.load_map_csv(path)
    return pm.loss_table_from_arrays(*grid)


def _factory(fn):
    return dataclasses.field(default_factory=fn)


def _default_vehicle():
    v = veh.VehicleParams()
    return v.replace(chassis=v.chassis.replace(mass=None))      # derived: the design's test mass (resolve)


@pytree_dataclass
class Design:
    """One truck: vehicle, engine, engine pump, wheel pump/motors, accumulator, reservoir, lines and controllers
    (driver, power management, allocation, stability control).

    ``design.get("accumulator.volume")`` and ``design.replace(**{"accumulator.volume": 0.1})`` work by dotted path.
    """
    vehicle: veh.VehicleParams = _factory(_default_vehicle)
    engine: eng.EngineParams = _factory(engine_from_files)
    pump: pm.PumpMotorParams = _factory(_default_pump)
    wheel_pm: pm.PumpMotorParams = _factory(_default_wheel_pm)
    accumulator: gas.GasParams = _factory(gas.GasParams)
    reservoir: gas.GasParams = _factory(lambda: gas.reservoir_params(volume=None))
    wheel_line: ln.LineParams = _factory(ln.LineParams)
    pump_line: ln.LineParams = _factory(ln.pump_line_params)
    hydraulics: HydraulicsParams = _factory(HydraulicsParams)
    layout: LayoutParams = _factory(LayoutParams)
    driver: DriverParams = _factory(DriverParams)
    power: PowerManagementParams = _factory(PowerManagementParams)
    allocation: AllocationParams = _factory(AllocationParams)
    vsc: VSCParams = _factory(VSCParams)
    mass: ms.MassParams = _factory(ms.MassParams)

    def get(self, path: str):
        """The value at a dotted path; a derived default is reported resolved."""
        value = get_path(self, path)
        return get_path(resolve(self), path) if value is None else value

    def replace(self, **updates) -> "Design":
        """A copy with each dotted path (or top-level field) replaced."""
        return replace_paths(self, **updates)


def paper_design(layout: str = "4WD", loss_set: str = "pourmovahed_uw", chassis: str = "paper") -> Design:
    # designs are immutable: build each variant once per precision (the derived defaults resolve computes with x64
    # off are float32 values, which a float64 run should not inherit; the tables are host float64 either way)
    return _paper_design(layout, loss_set, chassis, jnp.dtype(jnp.result_type(float)).name)


@functools.lru_cache(maxsize=None)
def _paper_design(layout: str, loss_set: str, chassis: str, precision: str) -> Design:
    """The paper's truck (SPEC §6), resolved. ``layout``: 4WD (four 55 cc P/Ms), FWD (two front 55 cc P/Ms, the
    paper's 2-motor truck) or FWD-110 (two front 110 cc P/Ms: the same total displacement). ``loss_set``: the P/M loss
    coefficients, ``pourmovahed_uw`` (default) or ``manufacturer``, used by both the wheel P/Ms and the engine pump.
    ``chassis``: the body's preset (:data:`hydrojax.components.chassis.PRESETS`): ``paper`` (the paper's values) or
    ``pickup`` (published full-size pickup data, compliance and roll steer included)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    coeffs = pm.loss_set(loss_set)   # raises naming the valid sets
    d = Design()
    d = d.replace(pump=d.pump.replace(**coeffs), wheel_pm=d.wheel_pm.replace(**coeffs))
    d = d.replace(**{"vehicle.chassis": ch.preset(chassis, d.vehicle.chassis)})
    if layout != "4WD":
        d = d.replace(**{"layout.rear_driven": 0.0})
    if layout == "FWD-110":
        d = d.replace(**{"wheel_pm.displacement": 110.0 * CC})
    return resolve(d)


def from_values(values: dict, engine=None, wheel_pm_table=None, pump_table=None, tire=None) -> Design:
    """The resolved design a config names: the paper design of its categorical choices (``layout``, ``loss_set``,
    ``chassis``; :data:`hydrojax.configs.CATEGORICAL`), the user's data if given (``engine`` maps; a
    ``LossTable`` for the wheel machines or the engine pump, which then use the table loss model; a tyre file's
    coefficients, ``tire`` a TireParams), then the dotted-path ``values``; every derived default the values do not
    set follows its parents (sweeps and ``hydrojax.tune``)."""
    merged = dict(values)
    layout = merged.pop("layout", "4WD")
    loss_set = merged.pop("loss_set", "pourmovahed_uw")
    chassis = merged.pop("chassis", "paper")
    d = paper_design(layout, loss_set, chassis)
    if engine is not None:
        d = d.replace(engine=engine)
    for name, table in (("wheel_pm", wheel_pm_table), ("pump", pump_table)):
        if table is not None:
            d = d.replace(**{name: getattr(d, name).replace(loss_model="table", table=table)})
    if tire is not None:
        d = d.replace(**{"vehicle.tire": d.vehicle.tire.replace(**{k: getattr(tire, k) for k in ty.FILE_FIELDS})})
    unset = {p: None for p in DERIVED if p not in merged}
    if layout == "FWD-110" and "wheel_pm.displacement" not in merged:
        merged["wheel_pm.displacement"] = float(d.wheel_pm.displacement)
    return resolve(d.replace(**unset).replace(**{k: float(v) for k, v in merged.items()}))


# ------------------------------------------------------------------------------------------------ derived defaults

_gas_prepare = jax.jit(gas.prepare)     # eager calls would re-trace its Newton loop every time


def hp_oil_swing(design: Design):
    """Oil volume the HP accumulator takes between pre-charge and SOC 1 (isothermal at max pressure), m^3."""
    return _gas_prepare(design.accumulator).oil_max


def derived_reservoir_volume(design: Design):
    """Reservoir shell volume holding the whole HP swing plus the margin at ``reservoir_p_limit`` (isothermal
    ideal-gas sizing at 0.7 -> 2 MPa is within 1 % of BB there): V = (1 + margin)*swing*p_lim/(p_lim - p0)."""
    h, r = design.hydraulics, design.reservoir
    swing = hp_oil_swing(design)
    return (1.0 + h.oil_margin) * swing * h.reservoir_p_limit / (h.reservoir_p_limit - r.p_precharge)


def mass_breakdown(design: Design) -> dict:
    """The design's mass line items and curb mass (kg, floats; :mod:`hydrojax.components.mass`): the donor truck
    less the driveline the hybrid removes, plus its hydraulic hardware sized by this design (vessels by volume and
    rated pressure, oil, machines by displacement, clutches where the engagement mode declutches), then ``etw`` (the
    EPA equivalent test weight) and ``fmvss126_load``. Derived defaults are resolved first."""
    d = resolve(design) if design.reservoir.volume is None else design
    n_pm = 2.0 * (_f(d.layout.front_driven) + _f(d.layout.rear_driven))
    clutched = round(_f(d.allocation.engagement)) >= 2                # declutch, loss_minimising
    b = ms.breakdown(d.mass, acc_volume=d.accumulator.volume, acc_p_max=d.accumulator.p_max,
                     acc_composite=d.hydraulics.vessel_composite, res_volume=d.reservoir.volume,
                     res_p_max=d.reservoir.p_max,
                     oil_volume=hp_oil_swing(d) * (1.0 + d.hydraulics.oil_margin),
                     wheel_pm_displacement=d.wheel_pm.displacement, n_wheel_pm=n_pm,
                     pump_displacement=d.pump.displacement, n_clutches=n_pm if clutched else 0.0)
    out = {k: _f(v) for k, v in b.items()}
    out["etw"] = _f(ms.equivalent_test_weight(out["curb"]))
    out["fmvss126_outriggers"] = _f(ms.fmvss126_outrigger_max_kg(out["curb"]))
    out["fmvss126_load"] = _f(ms.fmvss126_load(out["curb"], outrigger_kg=out["fmvss126_outriggers"]))
    return out


def resolve(design: Design) -> Design:
    """Fill every derived default that is unset (``None``) from its parents; values set explicitly are kept. The
    vehicle mass, when unset, is the design's EPA equivalent test weight (its curb mass from the mass model + 300 lb,
    in its inertia-weight class), resolved after the hydraulics it depends on and before the yaw inertia and tyre
    load that depend on it."""
    d = design
    for name in ("pump", "wheel_pm"):
        m = getattr(d, name)
        if m.speed_rated is None:
            d = d.replace(**{name: m.replace(speed_rated=pm.rated_speed(m))})
    if d.reservoir.volume is None:
        d = d.replace(**{"reservoir.volume": derived_reservoir_volume(d)})
    if d.vehicle.tire.fz_nominal is None:        # the tyre is sized for the rating, not for the test mass
        d = d.replace(**{"vehicle.tire": ty.with_nominal_load(d.vehicle.tire, ty.static_wheel_load(
            d.vehicle.chassis.gvwr, d.vehicle.chassis.g))})
    if d.vehicle.chassis.mass is None:           # the tests' loads: EPA ETW on cycles, FMVSS 126 in maneuvers
        b = mass_breakdown(d)
        d = d.replace(**{"vehicle.chassis.mass": b["etw"]})
        if d.vehicle.chassis.maneuver_mass is None:
            d = d.replace(**{"vehicle.chassis.maneuver_mass": b["fmvss126_load"]})
    return d.replace(vehicle=veh.resolve(d.vehicle))


# ------------------------------------------------------------------------------------------------ the table

# Derived defaults named at the design level (full dotted paths; the components' own notes use local names).
DERIVED = {
    "vehicle.chassis.mass": ("mass.*, accumulator.volume, accumulator.p_max, reservoir.volume, wheel_pm.displacement, "
                             "pump.displacement, layout.*, allocation.engagement, hydraulics.vessel_composite",
                             "test mass: the EPA equivalent test weight of the design's curb mass (mass model)"),
    "vehicle.chassis.maneuver_mass": ("the same as vehicle.chassis.mass",
                                      "handling test mass: the FMVSS 126 load of the design's curb mass (S6.3.2: + 168 "
                                      "kg interior load; S6.3.4: + the truck outriggers); = vehicle.chassis.mass when "
                                      "that is set"),
    "vehicle.chassis.izz": ("vehicle.chassis.maneuver_mass, vehicle.chassis.weight_front, vehicle.chassis.wheelbase",
                            None),
    "vehicle.tire.fz_nominal": ("vehicle.chassis.gvwr, vehicle.chassis.g",
                                "tyre nominal load FNOMIN*LFZO; default the average static wheel load at the GVWR, "
                                "GVWR*g/4 (the tyre is sized for the rating)"),
    "reservoir.volume": ("accumulator.*, reservoir.p_precharge, hydraulics.reservoir_p_limit, hydraulics.oil_margin",
                         "reservoir shell volume; default holds the HP oil swing plus the margin at the pressure limit"),
    "pump.speed_rated": ("pump.displacement, pump.speed_rated_ref, pump.displacement_rated_ref", None),
    "wheel_pm.speed_rated": ("wheel_pm.displacement, wheel_pm.speed_rated_ref, wheel_pm.displacement_rated_ref", None),
}


def parameters():
    """The table of every sweepable leaf of a design (a pandas DataFrame): path, unit, default (the paper design's
    value, derived ones resolved), min, max, description, derived_from."""
    import pandas as pd  # heavy: pandas only for this table (import hydrojax stays without it)
    raw = param_rows(Design())
    resolved = resolve(Design())
    rows = []
    for r in raw:
        r = dict(r)
        if r["default"] is None:
            r["default"] = float(np.asarray(get_path(resolved, r["path"])))
        r["default"] = float(np.asarray(r["default"]))
        r["derived_from"] = r["derived_from"] or ""
        if r["path"] in DERIVED:
            r["derived_from"], desc = DERIVED[r["path"]]
            r["description"] = desc or r["description"]
        rows.append(r)
    return pd.DataFrame(rows, columns=["path", "unit", "default", "min", "max", "description", "derived_from"])


# ------------------------------------------------------------------------------------------------ rules

def batch_size(designs) -> int:
    """Number of designs in a stacked batch (0-d leaves: a single design, 1)."""
    leaf = np.asarray(designs.vehicle.chassis.mass)
    return 1 if leaf.ndim == 0 else int(leaf.shape[0])


def stack_designs(designs) -> Design:
    """Stack resolved designs into one batched ``Design`` (leading axis = design). Each is resolved first, so derived
    defaults follow their own parents; static settings must agree."""
    designs = [resolve(d) for d in designs]
    structs = {jax.tree_util.tree_structure(d) for d in designs}
    if len(structs) != 1:
        raise ValueError("designs differ in static settings (loss model, tables' grids, ...) and cannot share a batch")
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(designs)):    # inside jit / grad
        return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *designs)
    # on the host: one transfer of every leaf, stacked by numpy, one device array per leaf (stacking each leaf's
    # scalars with jnp.stack dispatched ~300,000 small operations for a 512-design chunk: 5 s, against 0.4 s)
    host = jax.device_get(designs)
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *host)


def unstack_designs(batch: Design) -> list[Design]:
    n = batch_size(batch)
    return [jax.tree_util.tree_map(lambda x: x[i], batch) for i in range(n)]


def _rows_of(design: Design):
    return {r["path"]: r for r in param_rows(design)}


def check_rules(designs, top_speed_mps: float | None = None) -> list[list[str]]:
    """Per design, the messages of every rule it breaks (an empty list when valid).

    Rules: each parameter within its physical range (the table's min/max); SPEC §9's cross-parameter rules:
    pre-charge < max pressure <= P/M rating; SOC_high - dead band > 0; K_phi > m*g*(h_cg - h_ra); displacements,
    gear, volumes > 0; wheel P/M speed at the top speed <= its rated speed; the reservoir holds the HP swing. At least
    one axle driven. ``top_speed_mps`` defaults to the fastest shipped cycle (HWFET, 26.8 m/s).
    ``designs``: one design, a list, or a stacked batch.
    """
    if isinstance(designs, Design):
        designs = unstack_designs(designs) if batch_size(designs) > 1 or np.ndim(designs.vehicle.chassis.mass) else [designs]
    if top_speed_mps is None:
        top_speed_mps = max(float(load_cycle(n)[2].max()) for n in set(SHIPPED_CYCLES) - {"fuds"})
    return [_check_one(resolve(d), top_speed_mps) for d in designs]


def _f(x):
    return float(np.asarray(x))


def _check_one(d: Design, top_speed: float) -> list[str]:
    msgs = []
    for path, r in _rows_of(d).items():
        v = _f(r["default"])
        if not math.isfinite(v):
            msgs.append(f"{path} = {v}: must be a finite number")
        elif not r["min"] <= v <= r["max"]:
            msgs.append(f"{path} = {v:g} {r['unit']}: outside the physical range [{r['min']:g}, {r['max']:g}]")
    a = d.accumulator
    rating = min(_f(d.wheel_pm.p_max), _f(d.pump.p_max))
    if not _f(a.p_precharge) < _f(a.p_max):
        msgs.append(f"accumulator.p_precharge = {_f(a.p_precharge):g} Pa must be < accumulator.p_max = "
                    f"{_f(a.p_max):g} Pa")
    if _f(a.p_max) > rating:
        msgs.append(f"accumulator.p_max = {_f(a.p_max):g} Pa exceeds the pump/motor rating {rating:g} Pa")
    if not _f(d.power.soc_high) - _f(d.power.dead_band) > 0.0:
        msgs.append(f"power.soc_high - power.dead_band = {_f(d.power.soc_high) - _f(d.power.dead_band):g} must be > 0")
    msgs += veh.check(d.vehicle)
    for path in ("pump.displacement", "wheel_pm.displacement", "accumulator.volume", "reservoir.volume",
                 "vehicle.wheel.gear_ratio"):
        if not _f(get_path(d, path)) > 0.0:
            msgs.append(f"{path} = {_f(get_path(d, path)):g} must be > 0")
    if _f(d.layout.front_driven) + _f(d.layout.rear_driven) <= 0.0:
        msgs.append("layout.front_driven + layout.rear_driven = 0: no axle is driven")
    speed_pm = top_speed / _f(d.vehicle.tire.radius) * _f(d.vehicle.wheel.gear_ratio)
    if speed_pm > _f(d.wheel_pm.speed_rated):
        msgs.append(f"wheel P/M speed at the top cycle speed {top_speed:.1f} m/s is {speed_pm * 60 / (2 * math.pi):.0f} "
                    f"rpm > wheel_pm.speed_rated = {_f(d.wheel_pm.speed_rated) * 60 / (2 * math.pi):.0f} rpm "
                    f"(lower vehicle.wheel.gear_ratio or wheel_pm.displacement)")
    need = _f(derived_reservoir_volume(d))
    if _f(d.reservoir.volume) < need * (1.0 - 1e-6):
        msgs.append(f"reservoir.volume = {_f(d.reservoir.volume):g} m^3 is too small for the HP oil swing: needs >= "
                    f"{need:g} m^3 at hydraulics.reservoir_p_limit = {_f(d.hydraulics.reservoir_p_limit):g} Pa")
    return msgs
