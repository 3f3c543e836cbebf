"""Vehicle parameter record of eq. (2) and its file format (``configs/vehicles/*.toml``).

Shared by both sides: the plant integrates eq. (2) with it, the autopilot's observer
uses its sway terms (eq. 6c). Pure data plus a loader; stdlib only, the file rules
(runtime/files.py) and the pure-data parameter declaration
(sil/vehicle/firmware/parameters.py): the thrust limits start the flight controller's
MOT_* parameters and are held to their declared ranges.

The file keys carry their units (``m_kg``, ``N_rr_kg_m2``); this is the only place
that maps them to the paper's symbols. Reading happens once at start-up, never on
the simulation path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from runtime.errors import ConfigError
from runtime.files import read_toml
from sil.vehicle.firmware.parameters import PARAMETERS


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Rigid-body, added-mass and damping coefficients of eq. (2), SI units.

    Hydrodynamic derivatives keep the usual sign convention (negative numbers):
    ``X_udot`` [kg], ``X_u`` [kg/s], ``X_uu`` (= X_|u|u) [kg/m], and so on.
    """

    name: str
    m: float
    I_z: float
    X_udot: float
    Y_vdot: float
    N_rdot: float
    X_u: float
    X_uu: float
    Y_v: float
    Y_vv: float
    N_r: float
    N_rr: float
    tau_u_max: float
    tau_r_max: float

    # Derived terms of eq. (2), named as in the paper: computed once here, as the
    # dynamics read them at every plant step (sil/dynamics/model.py, inner_loop.py)
    m_u: float = field(init=False, repr=False)    # m - X_udot
    m_v: float = field(init=False, repr=False)    # m - Y_vdot
    m_r: float = field(init=False, repr=False)    # I_z - N_rdot
    m_uv: float = field(init=False, repr=False)   # m_u - m_v
    d_u0: float = field(init=False, repr=False)   # -X_u: d_u(0), the linear damping
    d_v0: float = field(init=False, repr=False)   # -Y_v: d_v(0)
    d_r0: float = field(init=False, repr=False)   # -N_r: d_r(0)
    # the terms eqs. (2a-c) read, in one tuple (unpacked once per call on the hot path):
    # (m_u, m_v, m_r, m_uv, d_u0, d_v0, d_r0, X_uu, Y_vv, N_rr)
    rates_terms: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        derive = object.__setattr__   # frozen: each set once, here
        derive(self, "m_u", self.m - self.X_udot)
        derive(self, "m_v", self.m - self.Y_vdot)
        derive(self, "m_r", self.I_z - self.N_rdot)
        derive(self, "m_uv", self.m_u - self.m_v)
        derive(self, "d_u0", -self.X_u)
        derive(self, "d_v0", -self.Y_v)
        derive(self, "d_r0", -self.N_r)
        derive(self, "rates_terms", (self.m_u, self.m_v, self.m_r, self.m_uv, self.d_u0,
                                     self.d_v0, self.d_r0, self.X_uu, self.Y_vv, self.N_rr))

    def d_u(self, u_r: float) -> float:
        """Surge damping d_ur(u_r) = -X_u - X_|u|u |u_r| [kg/s]."""
        return self.d_u0 - self.X_uu * abs(u_r)

    def d_v(self, v_r: float) -> float:
        """Sway damping d_vr(v_r) = -Y_v - Y_|v|v |v_r| [kg/s]."""
        return self.d_v0 - self.Y_vv * abs(v_r)

    def d_r(self, r: float) -> float:
        """Yaw damping d_r(r) = -N_r - N_|r|r |r| [kg m^2/s]."""
        return self.d_r0 - self.N_rr * abs(r)

# file key -> (VehicleParams field, sign the value must have: +1 positive, -1 not positive)
_KEYS: dict[str, tuple[str, int]] = {
    "m_kg": ("m", +1),
    "I_z_kg_m2": ("I_z", +1),
    "X_udot_kg": ("X_udot", -1),
    "Y_vdot_kg": ("Y_vdot", -1),
    "N_rdot_kg_m2": ("N_rdot", -1),
    "X_u_kg_per_s": ("X_u", -1),
    "X_uu_kg_per_m": ("X_uu", -1),
    "Y_v_kg_per_s": ("Y_v", -1),
    "Y_vv_kg_per_m": ("Y_vv", -1),
    "N_r_kg_m2_per_s": ("N_r", -1),
    "N_rr_kg_m2": ("N_rr", -1),
    "tau_u_max_N": ("tau_u_max", +1),
    "tau_r_max_N_m": ("tau_r_max", +1),
}
_TEXT_KEYS = {"name", "parameter_set", "source"}
# file key -> the flight-controller parameter it starts (its range applies to the key)
_PARAM_OF_KEY = {p.model_key: p for p in PARAMETERS if p.model_key}


def model_value(params: VehicleParams, key: str) -> float:
    """The value the file key ``key`` (e.g. ``tau_u_max_N``) gave ``params``."""
    return getattr(params, _KEYS[key][0])


def load_vehicle(path: str | Path) -> VehicleParams:
    """Load and validate a vehicle file; raise ConfigError naming key, value and rule."""
    path = Path(path)
    data = read_toml(path, "vehicle file")     # the file rules: runtime/files.py
    return vehicle_from_mapping(data, source=str(path))


def vehicle_from_mapping(data: dict, source: str = "vehicle") -> VehicleParams:
    problems = [f"unknown key '{k}' (allowed: {', '.join(sorted(_KEYS) + sorted(_TEXT_KEYS))})"
                for k in data if k not in _KEYS and k not in _TEXT_KEYS]
    values: dict[str, float] = {}
    for key, (attr, sign) in _KEYS.items():
        if key not in data:
            problems.append(f"missing key '{key}'")
            continue
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            problems.append(f"'{key}' = {v!r}: must be a finite number")
        elif sign > 0 and v <= 0:
            problems.append(f"'{key}' = {v!r}: must be > 0")
        elif sign < 0 and v > 0:
            problems.append(f"'{key}' = {v!r}: must be <= 0 (hydrodynamic derivatives are negative)")
        elif (p := _PARAM_OF_KEY.get(key)) is not None and not p.low <= v <= p.high:
            problems.append(f"'{key}' = {v!r}: must be in [{p.low:g}, {p.high:g}] (the range "
                            f"of the flight-controller parameter {p.name})")
        else:
            values[attr] = float(v)
    if problems:
        raise ConfigError(problems, source=source)
    return VehicleParams(name=str(data.get("name", Path(source).stem)), **values)
