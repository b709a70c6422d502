"""Tyre files: the PAC2002 coefficient JSON the package ships (``data/tire/suv_pac2002.json``) and the TYDEX/ADAMS
tyre property file (``.tir``) tyre suppliers ship. Both are read into the pure-slip coefficients the model keeps
(:data:`PURE_SLIP`) and the unloaded radius, in metres; errors name the file and the entry.
:func:`hydrojax.components.tire.tire_params_from_values` checks them against the parameter ranges and builds the
tyre; :func:`hydrojax.design.tire_from_file` does both."""
from __future__ import annotations

import json

from .package import load_json

__all__ = ["TIRE_FILE", "PURE_SLIP", "TIR_FORMATS", "read_json", "parse_tir", "read_tir"]

TIRE_FILE = "tire/suv_pac2002.json"
PURE_SLIP = ("PCX1", "PDX1", "PDX2", "PEX1", "PEX2", "PEX3", "PKX1", "PKX2", "PKX3",
             "PCY1", "PDY1", "PDY2", "PEY1", "PEY2", "PKY1", "PKY2")
TIR_FORMATS = ("PAC2002", "MF_52")     # [MODEL] PROPERTY_FILE_FORMAT values read as PAC2002 (MF 5.2 is its name)
_LENGTH = {"meter": 1.0, "m": 1.0, "mm": 1e-3, "millimeter": 1e-3}


def read_json(path=None) -> dict[str, float]:
    """The :data:`PURE_SLIP` coefficients and ``unloaded_radius`` of a coefficient JSON (``{"coefficients": {...}}``;
    None: the shipped :data:`TIRE_FILE`). The asymmetric shifts and PEX4/PEY3 in the file are not read (the model
    sets them to 0). KeyError naming the file on a missing coefficient."""
    if path is None:
        data = load_json(TIRE_FILE)
    else:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    coef = data["coefficients"]
    missing = [k for k in PURE_SLIP + ("UNLOADED_RADIUS",) if k not in coef]
    if missing:
        raise KeyError(f"tyre file {path or TIRE_FILE}: missing coefficients {missing}")
    return {**{k: float(coef[k]) for k in PURE_SLIP}, "unloaded_radius": float(coef["UNLOADED_RADIUS"])}


def parse_tir(text: str, source: str = "<tir>") -> dict:
    """The ``KEY = value`` entries of a TYDEX/ADAMS tyre property file (``.tir``) by section, upper-case: ``{"MODEL":
    {"PROPERTY_FILE_FORMAT": "PAC2002", ...}, "LONGITUDINAL_COEFFICIENTS": {"PCX1": 1.65, ...}, ...}``. Numbers
    become floats, quoted strings their text; ``$`` starts a comment, ``!`` a comment line. ValueError naming the
    file and the line on a line that is none of these."""
    out, section = {}, None
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("$", 1)[0].strip()
        if not line or line.startswith("!"):
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1].strip().upper()
            out.setdefault(section, {})
            continue
        key, sep, value = line.partition("=")
        if not sep or section is None or not key.strip():
            raise ValueError(f"{source}: line {n}: {raw.strip()!r} is not a [SECTION] nor a KEY = value entry"
                             + ("" if section else " (before the first section)"))
        value = value.strip()
        if value[:1] in ("'", '"'):
            out[section][key.strip().upper()] = value.strip("'\"")
            continue
        try:
            out[section][key.strip().upper()] = float(value)
        except ValueError:
            raise ValueError(f"{source}: line {n}: {key.strip()} = {value!r} is not a number") from None
    return out


def read_tir(path: str) -> dict[str, float]:
    """The :data:`PURE_SLIP` coefficients and ``unloaded_radius`` (``[UNITS] LENGTH`` in metres or mm) of a PAC2002
    tyre property file; as for the JSON, the asymmetric shifts, camber terms, FNOMIN and the scaling factors are not
    read (``fz_nominal`` follows the truck). ValueError naming the file and the entry on a wrong format or a missing
    or non-numeric coefficient."""
    with open(path, encoding="utf-8") as f:
        sections = parse_tir(f.read(), path)
    fmt = str(sections.get("MODEL", {}).get("PROPERTY_FILE_FORMAT", "")).upper()
    if fmt not in TIR_FORMATS:
        raise ValueError(f"{path}: [MODEL] PROPERTY_FILE_FORMAT = {fmt or 'none'!r}: expected "
                         f"{' or '.join(TIR_FORMATS)} (this model reads the PAC2002 pure-slip coefficients)")
    unit = str(sections.get("UNITS", {}).get("LENGTH", "meter")).lower()
    if unit not in _LENGTH:
        raise ValueError(f"{path}: [UNITS] LENGTH = {unit!r}: expected meter or mm")
    flat = {}
    for entries in sections.values():
        flat.update(entries)
    out = {}
    for key in PURE_SLIP + ("UNLOADED_RADIUS",):
        if key not in flat:
            raise ValueError(f"{path}: no {key} (a PAC2002 file has it in its coefficient sections)")
        v = flat[key]
        if not isinstance(v, float):
            raise ValueError(f"{path}: {key} = {v!r} is not a number")
        out[key] = v
    out["unloaded_radius"] = out.pop("UNLOADED_RADIUS") * _LENGTH[unit]
    return out
