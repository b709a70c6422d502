"""hydrojax: a JAX batch simulator for hydraulic hybrid vehicles with hydrostatic wheel drives.

Public interface (the sweep, tuning and report commands use nothing else):

- ``paper_design(layout, loss_set)`` -> ``Design``; ``design.get(path)``, ``design.replace(**{path: value})``;
  ``stack_designs([...])`` batches designs.
- ``parameters()`` the table of every sweepable leaf; ``check_rules(designs)`` the rules each design breaks.
- ``drive_cycle(name_or_csv)``, ``acceleration(...)`` scenario builders.
- ``simulate(scenario, designs, dt=DEFAULT_DT, log_every=None, dtype=float32)`` -> ``(metrics, history)``.
"""
import os as _os

# Split batches over the CPU cores: XLA sees one host device per core (capped at 8) unless the user chose
# otherwise. Only effective if set before JAX initialises its backends; ignored by GPU devices.
if "xla_force_host_platform_device_count" not in _os.environ.get("XLA_FLAGS", ""):
    _n = int(_os.environ.get("HYDROJAX_HOST_DEVICES", min(_os.cpu_count() or 1, 8)))
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={_n}").strip()

from . import numerics, params, tables, units  # noqa: E402,F401
from .design import Design, check_rules, paper_design, parameters, stack_designs, unstack_designs  # noqa: E402
from .scenarios import Scenario, acceleration, drive_cycle, sine_with_dwell, slowly_increasing_steer  # noqa: E402
from .simulate import DEFAULT_DT, FLAGS, MANEUVER_METRICS, METRICS, decode_flags, simulate, trajectory  # noqa: E402

__version__ = "0.1.0"
__all__ = ["Design", "paper_design", "parameters", "check_rules", "stack_designs", "unstack_designs", "Scenario",
           "drive_cycle", "acceleration", "sine_with_dwell", "slowly_increasing_steer", "simulate", "trajectory",
           "DEFAULT_DT", "FLAGS", "METRICS", "MANEUVER_METRICS", "decode_flags"]
