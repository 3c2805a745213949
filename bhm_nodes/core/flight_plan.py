"""Flight plans: the future load of a battery, leg by leg (format: docs/formats.md; energy model: docs/equations.md).

A flight plan is a list of legs from t = 0, the first sample of the flight. Each leg holds a
constant load for `duration_s`: a **power** in W or a **current** in A at the terminals of the
battery the plan is for (pack level, discharge positive). A leg may instead be given by the
drone energy model below, and is then turned into a power leg when the plan is loaded.

Mixed plans: legs keep their own kind. A predictor solves a power leg for the current at every
step (`i = P/v`, the current rises as the voltage sags, as a multirotor's does) and applies a
current leg as it is; the load multiplier of the prediction (`uncertainty`) scales either.

After the last leg (`after_last_leg`): `repeat` keeps the last leg's load until end of discharge
(paper 002: "the load predicted for phase 4 is assumed to continue until EOD"); `rest` draws
nothing (a current leg of 0 A), so a prediction may reach no EOD.

Drone energy model (paper 000 section 2.1; docs/equations.md). Masses in kg, `g = 9.80665 m/s^2`,
`m = m_v + m_p` (vehicle plus payload):

- Cruise, eq 1 as printed, in paper 000's own units (speed in **km/h**, power in **kW**):
  `P[kW] = m v[km/h] / (370 eta r) + P_elec[kW]`. It is the power `m g v / (eta r)` against the
  drag `m g / r` of a lift-to-drag ratio `r` at speed `v`: 370 is `3600 / g = 367`
  rounded, which absorbs g and the km/h and kW units. Paper 000's example (m_p = 2, m_v = 4,
  r = 3, eta = 0.5, P_elec = 0.1 kW, v = 45 km/h) gives 0.5865 kW, its "0.59 kW".
  Eq 1 is a lift-to-drag (fixed-wing like) estimate: at low speed it falls to `P_elec`, which a
  multirotor cannot fly on. `cruise_min_hover_fraction` (default 0, eq 1 as printed) floors the
  cruise power at that fraction of the hover power.
- Worst-case energy, eq 2, kWh for `d` km: `E = d/(1 - HWF) (m/(370 eta r) + P_elec/v)`, i.e.
  eq 1's power over the flight time `d / (v (1 - HWF))` h: the headwind factor `HWF` lowers the
  ground speed to `v (1 - HWF)` and leaves the power at airspeed `v` unchanged. A distance leg
  takes its duration from this ground speed.
- Cost per km, eq 3: `C_elec/Char_eff (m/(370 eta r) + P_elec/v)` $/km with `C_elec`
  0.12 $/kWh and `Char_eff` 0.8. The paper prints `m/(370/r)` (read here as `370 r`) without
  eta; eta is put back so that eq 3 is eq 2's energy per km (HWF = 0) times the price.
- Hover, momentum theory (SI units): `P = (m g)^1.5 / sqrt(2 rho A) / eta + P_elec`, rotor disk
  area `A = n_rotors pi D^2 / 4` (no overlap correction), air density `rho` (1.225 kg/m^3 at sea
  level). Momentum theory gives it without `P_elec`: the electronics draw it in every leg, so it is added
  here as in eq 1.
- Climb at `V_c` m/s, momentum theory of axial climb: `P = T (V_c/2 + sqrt(V_c^2/4 + v_h^2))
  / eta + P_elec` with `T = m g` and the induced hover velocity `v_h = sqrt(T / (2 rho A))`
  (`V_c = 0` gives the hover power).
- Descent: momentum theory has no valid solution in the vortex-ring state (descent slower than
  about `2 v_h`, 10-12 m/s for a drone), where the rotors still carry the weight: the hover power
  is used, a conservative value.

`power_share` (default 1) is the fraction of the vehicle's electrical power drawn from the
battery the plan is for (a drone with several packs in parallel or on separate motors).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bhm_nodes.config.schema import number, reject_unknown
from bhm_nodes.config.yaml_files import read_yaml_file, YamlFileError

FloatArray = NDArray[np.float64]

G_MPS2 = 9.80665
RHO_SEA_LEVEL_KG_M3 = 1.225
KMH_PER_MPS = 3.6
EQ1_CONSTANT = 370.0            # paper 000 eq 1-3, as printed

KIND_POWER = 'power'
KIND_CURRENT = 'current'
LOAD_KINDS = (KIND_POWER, KIND_CURRENT)
AFTER_LAST_LEG = ('repeat', 'rest')
ENERGY_MODES = ('cruise', 'hover', 'climb', 'descend')


class FlightPlanError(ValueError):
    """A flight-plan file is missing, malformed, or describes an impossible plan."""


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


# --- The drone energy model (docs/equations.md) ------------------------------------------------------------

@dataclass(frozen=True)
class Vehicle:
    """A drone for the energy model (docs/equations.md); every value in SI units unless named otherwise.

    `mass_kg` is the vehicle without payload (paper 000's `m_v`); `lift_to_drag` is `r`,
    `efficiency` is `eta` (electrical to useful power: motors, propellers, ESCs), `electronics_w`
    is `P_elec` in W (eq 1 takes kW). `rotor_count` and `rotor_diameter_m` are needed for hover,
    climb and descent (momentum theory), and for a cruise floor above zero.
    """

    mass_kg: float
    lift_to_drag: float = 3.0
    efficiency: float = 0.5
    electronics_w: float = 100.0
    rotor_count: int | None = None
    rotor_diameter_m: float | None = None
    air_density_kg_m3: float = RHO_SEA_LEVEL_KG_M3
    cruise_min_hover_fraction: float = 0.0
    power_share: float = 1.0

    def __post_init__(self) -> None:
        for label in ('mass_kg', 'lift_to_drag', 'air_density_kg_m3'):
            value = getattr(self, label)
            if not (_finite(value) and value > 0):
                msg = f'{label} must be a positive number, got {value!r}'
                raise ValueError(msg)
        for label in ('efficiency', 'power_share'):
            value = getattr(self, label)
            if not (_finite(value) and 0 < value <= 1):
                msg = f'{label} must be in (0, 1], got {value!r}'
                raise ValueError(msg)
        if not (_finite(self.electronics_w) and self.electronics_w >= 0):
            msg = f'electronics_w must be a number >= 0, got {self.electronics_w!r}'
            raise ValueError(msg)
        if not (_finite(self.cruise_min_hover_fraction)
                and 0 <= self.cruise_min_hover_fraction <= 2):
            msg = (f'cruise_min_hover_fraction must be in [0, 2], got '
                   f'{self.cruise_min_hover_fraction!r}')
            raise ValueError(msg)
        if self.rotor_count is not None and (
                isinstance(self.rotor_count, bool) or not isinstance(self.rotor_count, int)
                or self.rotor_count < 1):
            msg = f'rotor_count must be a whole number >= 1, got {self.rotor_count!r}'
            raise ValueError(msg)
        if self.rotor_diameter_m is not None and not (
                _finite(self.rotor_diameter_m) and self.rotor_diameter_m > 0):
            msg = f'rotor_diameter_m must be a positive number, got {self.rotor_diameter_m!r}'
            raise ValueError(msg)

    @property
    def has_rotors(self) -> bool:
        """True when the rotor geometry for momentum theory is known."""
        return self.rotor_count is not None and self.rotor_diameter_m is not None

    @property
    def rotor_area_m2(self) -> float:
        """Total rotor disk area `n pi D^2 / 4`, m^2."""
        if self.rotor_count is None or self.rotor_diameter_m is None:
            msg = ('momentum theory needs the rotor geometry: give rotor_count and '
                   'rotor_diameter_m')
            raise ValueError(msg)
        return self.rotor_count * math.pi * self.rotor_diameter_m ** 2 / 4.0


def _check_payload(payload_kg: float) -> None:
    if not (_finite(payload_kg) and payload_kg >= 0):
        msg = f'payload_kg must be a number >= 0, got {payload_kg!r}'
        raise ValueError(msg)


def _check_speed_kmh(speed_kmh: float) -> None:
    if not (_finite(speed_kmh) and speed_kmh > 0):
        msg = f'speed_kmh must be a positive number, got {speed_kmh!r}'
        raise ValueError(msg)


def eq1_power_w(vehicle: Vehicle, *, speed_kmh: float, payload_kg: float = 0.0) -> float:
    """Paper 000 eq 1 as printed, in W: `1000 ((m_p + m_v) v/(370 eta r) + P_elec)`, v km/h."""
    _check_payload(payload_kg)
    _check_speed_kmh(speed_kmh)
    mass = vehicle.mass_kg + payload_kg
    kw = (mass * speed_kmh / (EQ1_CONSTANT * vehicle.efficiency * vehicle.lift_to_drag)
          + vehicle.electronics_w / 1000.0)
    return 1000.0 * kw


def _induced_hover_velocity_mps(vehicle: Vehicle, thrust_n: float) -> float:
    return math.sqrt(thrust_n / (2.0 * vehicle.air_density_kg_m3 * vehicle.rotor_area_m2))


def hover_power_w(vehicle: Vehicle, *, payload_kg: float = 0.0) -> float:
    """Momentum-theory hover power `(m g)^1.5 / sqrt(2 rho A) / eta + P_elec`, W."""
    _check_payload(payload_kg)
    thrust = (vehicle.mass_kg + payload_kg) * G_MPS2
    ideal = thrust ** 1.5 / math.sqrt(2.0 * vehicle.air_density_kg_m3 * vehicle.rotor_area_m2)
    return ideal / vehicle.efficiency + vehicle.electronics_w


def climb_power_w(vehicle: Vehicle, *, climb_rate_mps: float, payload_kg: float = 0.0) -> float:
    """Momentum theory of axial climb: `T (Vc/2 + sqrt(Vc^2/4 + v_h^2)) / eta + P_elec`, W."""
    _check_payload(payload_kg)
    if not (_finite(climb_rate_mps) and climb_rate_mps >= 0):
        msg = f'climb_rate_mps must be a number >= 0, got {climb_rate_mps!r}'
        raise ValueError(msg)
    thrust = (vehicle.mass_kg + payload_kg) * G_MPS2
    v_h = _induced_hover_velocity_mps(vehicle, thrust)
    half = 0.5 * climb_rate_mps
    ideal = thrust * (half + math.sqrt(half * half + v_h * v_h))
    return ideal / vehicle.efficiency + vehicle.electronics_w


def descent_power_w(vehicle: Vehicle, *, payload_kg: float = 0.0) -> float:
    """Descent power: the hover power (vortex-ring state, see the module docstring), W."""
    return hover_power_w(vehicle, payload_kg=payload_kg)


def cruise_power_w(vehicle: Vehicle, *, speed_kmh: float, payload_kg: float = 0.0) -> float:
    """Eq 1 floored at `cruise_min_hover_fraction` times the hover power, W."""
    eq1 = eq1_power_w(vehicle, speed_kmh=speed_kmh, payload_kg=payload_kg)
    if vehicle.cruise_min_hover_fraction <= 0:
        return eq1
    return max(eq1, vehicle.cruise_min_hover_fraction * hover_power_w(vehicle,
                                                                       payload_kg=payload_kg))


def _check_headwind(headwind_factor: float) -> None:
    if not (_finite(headwind_factor) and 0 <= headwind_factor < 1):
        msg = f'headwind_factor must be in [0, 1), got {headwind_factor!r}'
        raise ValueError(msg)


def worst_case_energy_kwh(vehicle: Vehicle, *, distance_km: float, speed_kmh: float,
                          payload_kg: float = 0.0, headwind_factor: float = 0.0) -> float:
    """Paper 000 eq 2: `d/(1 - HWF) ((m_p + m_v)/(370 eta r) + P_elec/v)`, kWh (v in km/h)."""
    _check_payload(payload_kg)
    _check_speed_kmh(speed_kmh)
    _check_headwind(headwind_factor)
    if not (_finite(distance_km) and distance_km >= 0):
        msg = f'distance_km must be a number >= 0, got {distance_km!r}'
        raise ValueError(msg)
    mass = vehicle.mass_kg + payload_kg
    per_km = (mass / (EQ1_CONSTANT * vehicle.efficiency * vehicle.lift_to_drag)
              + vehicle.electronics_w / 1000.0 / speed_kmh)
    return distance_km / (1.0 - headwind_factor) * per_km


def energy_cost_per_km_usd(vehicle: Vehicle, *, speed_kmh: float, payload_kg: float = 0.0,
                           electricity_usd_per_kwh: float = 0.12,
                           charging_efficiency: float = 0.8) -> float:
    """Paper 000 eq 3 with eta restored: `C_elec/Char_eff ((m_p + m_v)/(370 eta r) + P_elec/v)`."""
    if not (_finite(electricity_usd_per_kwh) and electricity_usd_per_kwh >= 0):
        msg = f'electricity_usd_per_kwh must be a number >= 0, got {electricity_usd_per_kwh!r}'
        raise ValueError(msg)
    if not (_finite(charging_efficiency) and 0 < charging_efficiency <= 1):
        msg = f'charging_efficiency must be in (0, 1], got {charging_efficiency!r}'
        raise ValueError(msg)
    energy = worst_case_energy_kwh(vehicle, distance_km=1.0, speed_kmh=speed_kmh,
                                   payload_kg=payload_kg)
    return electricity_usd_per_kwh / charging_efficiency * energy


# --- Legs and plans --------------------------------------------------------------------------

@dataclass(frozen=True)
class FlightLeg:
    """A constant load held for `duration_s`: a power (W) or a current (A), discharge positive.

    `note` says where the value comes from (for energy-model legs, the formula and its inputs).
    """

    duration_s: float
    kind: str
    value: float
    name: str = ''
    note: str = ''

    def __post_init__(self) -> None:
        if not (_finite(self.duration_s) and self.duration_s > 0):
            msg = f'duration_s must be a positive number, got {self.duration_s!r}'
            raise ValueError(msg)
        if self.kind not in LOAD_KINDS:
            msg = f'kind must be one of {LOAD_KINDS}, got {self.kind!r}'
            raise ValueError(msg)
        if not (_finite(self.value) and self.value >= 0):
            unit = 'W' if self.kind == KIND_POWER else 'A'
            msg = (f'a {self.kind} leg needs a number >= 0 ({unit}, discharge positive), '
                   f'got {self.value!r}')
            raise ValueError(msg)

    @property
    def is_power(self) -> bool:
        """True for a power leg, False for a current leg."""
        return self.kind == KIND_POWER


def _frozen(values: ArrayLike, dtype: type) -> NDArray[Any]:
    arr = np.array(values, dtype=dtype)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True)
class FlightPlan:
    """The legs of a flight from t = 0, the load multiplier's half-width, and what follows.

    `uncertainty` `u` in [0, 1): a prediction draws the future load as the plan's load times a
    multiplier from `U(1 - u, 1 + u)` (paper 002: u = 0.3). `after_last_leg`: `repeat` (the
    last leg's load until EOD) or `rest` (no load).
    """

    legs: tuple[FlightLeg, ...]
    uncertainty: float = 0.3
    after_last_leg: str = 'repeat'
    name: str = ''
    source: str = ''
    _ends_s: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _values: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _is_power: NDArray[np.bool_] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.legs, list):
            object.__setattr__(self, 'legs', tuple(self.legs))
        if not self.legs:
            msg = 'a flight plan needs at least one leg'
            raise ValueError(msg)
        for k, leg in enumerate(self.legs):
            if not isinstance(leg, FlightLeg):
                msg = f'legs[{k}] must be a FlightLeg, got {type(leg).__name__}'
                raise TypeError(msg)
        if not (_finite(self.uncertainty) and 0 <= self.uncertainty < 1):
            msg = f'uncertainty must be in [0, 1), got {self.uncertainty!r}'
            raise ValueError(msg)
        if self.after_last_leg not in AFTER_LAST_LEG:
            msg = f'after_last_leg must be one of {AFTER_LAST_LEG}, got {self.after_last_leg!r}'
            raise ValueError(msg)
        object.__setattr__(self, '_ends_s',
                           _frozen(np.cumsum([leg.duration_s for leg in self.legs]), float))
        object.__setattr__(self, '_values', _frozen([leg.value for leg in self.legs], float))
        object.__setattr__(self, '_is_power', _frozen([leg.is_power for leg in self.legs], bool))

    @property
    def duration_s(self) -> float:
        """Total duration of the legs, s."""
        return float(self._ends_s[-1])

    @property
    def ends_s(self) -> NDArray[np.float64]:
        """End time of each leg, s from the plan's start (read-only)."""
        return self._ends_s

    @property
    def starts_s(self) -> NDArray[np.float64]:
        """Start time of each leg, s from the plan's start."""
        return np.concatenate([[0.0], self._ends_s[:-1]])

    @property
    def values(self) -> NDArray[np.float64]:
        """Load of each leg, W or A (read-only)."""
        return self._values

    @property
    def is_power(self) -> NDArray[np.bool_]:
        """True for the power legs (read-only)."""
        return self._is_power

    def leg_index_at(self, t_s: ArrayLike) -> NDArray[np.intp]:
        """Index of the leg in force at `t_s` (a leg holds on `[start, end)`).

        Before t = 0 the first leg; after the last leg its index with `repeat`, and
        `len(legs)` (no leg: rest) with `rest`.
        """
        t = np.asarray(t_s, dtype=float)
        idx = np.searchsorted(self._ends_s, t, side='right')
        last = len(self.legs) - 1 if self.after_last_leg == 'repeat' else len(self.legs)
        return np.minimum(idx, last).astype(np.intp)

    def load_at(self, t_s: ArrayLike) -> tuple[NDArray[np.str_], FloatArray]:
        """Return `(kind, value)` at each `t_s`: 'power' (W) or 'current' (A), vectorized.

        Shapes follow `t_s`. After the plan with `rest`: ('current', 0.0).
        """
        idx = self.leg_index_at(t_s)
        n = len(self.legs)
        inside = idx < n
        safe = np.minimum(idx, n - 1)
        values = np.where(inside, self._values[safe], 0.0)
        kinds = np.where(inside & self._is_power[safe], KIND_POWER, KIND_CURRENT)
        return kinds, values.astype(float)

    def remaining(self, t_s: float) -> FlightPlan:
        """The plan from `t_s` on, re-timed to start at 0 (what a prediction at `t_s` needs).

        The leg in force at `t_s` is shortened to what is left of it. Past the end of the plan:
        the last leg alone with `repeat`, a 0 A leg with `rest`.
        """
        if not math.isfinite(t_s):
            msg = f't_s must be a finite number, got {t_s!r}'
            raise ValueError(msg)
        if t_s <= 0:
            return self
        k = int(self.leg_index_at(t_s))
        if k >= len(self.legs) or t_s >= self.duration_s:
            if self.after_last_leg == 'repeat':
                return replace(self, legs=(self.legs[-1],))
            return replace(self, legs=(FlightLeg(1.0, KIND_CURRENT, 0.0, name='rest'),))
        left = float(self._ends_s[k]) - t_s
        legs = [replace(self.legs[k], duration_s=left)] + list(self.legs[k + 1:])
        return replace(self, legs=tuple(legs))

    def mean_load(self, kind: str) -> float:
        """Time-weighted mean of the legs of one kind over their own duration (NaN if none)."""
        if kind not in LOAD_KINDS:
            msg = f'kind must be one of {LOAD_KINDS}, got {kind!r}'
            raise ValueError(msg)
        mask = self._is_power if kind == KIND_POWER else ~self._is_power
        durations = np.diff(np.concatenate([[0.0], self._ends_s]))[mask]
        if not durations.size:
            return math.nan
        return float(np.sum(durations * self._values[mask]) / np.sum(durations))


# --- The file ----------------------------------------------------------------------------------

_TOP_KEYS = ('name', 'source', 'assumptions', 'vehicle', 'legs', 'uncertainty',
             'after_last_leg')
_VEHICLE_KEYS = ('mass_kg', 'lift_to_drag', 'efficiency', 'electronics_w', 'rotor_count',
                 'rotor_diameter_m', 'air_density_kg_m3', 'cruise_min_hover_fraction',
                 'power_share')
_LEG_KEYS = ('name', 'note', 'duration_s', 'distance_km', 'height_m', 'power_w', 'current_a',
             'energy_model')
_ENERGY_KEYS = ('mode', 'payload_kg', 'speed_kmh', 'speed_mps', 'climb_rate_mps',
                'descent_rate_mps', 'headwind_factor') + _VEHICLE_KEYS


def _vehicle(section: dict[str, Any], where: str) -> dict[str, Any]:
    """The vehicle keys of `section`, type-checked (the cross-field rules are Vehicle's)."""
    out: dict[str, Any] = {}
    for key in _VEHICLE_KEYS:
        if key not in section:
            continue
        if key == 'rotor_count':
            value = section[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                msg = f'{where}.rotor_count must be a whole number >= 1, got {value!r}'
                raise FlightPlanError(msg)
            out[key] = value
        else:
            out[key] = number(section, key, where)
    return out


def _exactly_one(section: dict[str, Any], keys: tuple[str, ...], where: str) -> str:
    given = [k for k in keys if k in section]
    if len(given) != 1:
        have = f'got {given}' if given else 'got none'
        msg = f'{where} needs exactly one of {list(keys)}, {have}'
        raise FlightPlanError(msg)
    return given[0]


def _energy_leg(leg: dict[str, Any], vehicle_defaults: dict[str, Any], where: str,
                name: str) -> FlightLeg:
    em_where = f'{where}.energy_model'
    em = leg['energy_model']
    if not isinstance(em, dict):
        msg = f'{em_where} must be a mapping, got {type(em).__name__}'
        raise FlightPlanError(msg)
    reject_unknown(em, _ENERGY_KEYS, em_where)
    mode = em.get('mode', 'cruise')
    if mode not in ENERGY_MODES:
        msg = f'{em_where}.mode must be one of {list(ENERGY_MODES)}, got {mode!r}'
        raise FlightPlanError(msg)
    params = {**vehicle_defaults, **_vehicle(em, em_where)}
    if 'mass_kg' not in params:
        msg = f'{em_where}: mass_kg is needed (in the plan\'s vehicle section or here)'
        raise FlightPlanError(msg)
    try:
        vehicle = Vehicle(**params)
    except ValueError as err:
        msg = f'{em_where} (vehicle): {err}'
        raise FlightPlanError(msg) from err
    payload = (number(em, 'payload_kg', em_where, nonnegative=True) if 'payload_kg' in em
               else 0.0)
    allowed_by_mode = {
        'cruise': ('speed_kmh', 'speed_mps', 'headwind_factor'),
        'hover': (),
        'climb': ('climb_rate_mps',),
        'descend': ('descent_rate_mps',),
    }
    for key in ('speed_kmh', 'speed_mps', 'headwind_factor', 'climb_rate_mps',
                'descent_rate_mps'):
        if key in em and key not in allowed_by_mode[mode]:
            msg = f'{em_where}.{key} does not apply to mode {mode!r}'
            raise FlightPlanError(msg)
    duration_keys = {'cruise': ('duration_s', 'distance_km'), 'hover': ('duration_s',),
                     'climb': ('duration_s', 'height_m'), 'descend': ('duration_s', 'height_m')}
    for key in ('distance_km', 'height_m'):
        if key in leg and key not in duration_keys[mode]:
            msg = f'{where}.{key} does not apply to energy_model mode {mode!r}'
            raise FlightPlanError(msg)
    duration_key = _exactly_one(leg, duration_keys[mode], where)
    duration = math.nan          # set below from duration_s, distance_km or height_m
    mass = vehicle.mass_kg + payload
    share = vehicle.power_share
    needs_rotors = mode != 'cruise' or vehicle.cruise_min_hover_fraction > 0
    if needs_rotors and not vehicle.has_rotors:
        why = (f'mode {mode!r}' if mode != 'cruise' else 'cruise_min_hover_fraction > 0')
        msg = (f'{em_where}: {why} needs momentum theory: give rotor_count and '
               'rotor_diameter_m (in the plan\'s vehicle section or here)')
        raise FlightPlanError(msg)
    if mode == 'cruise':
        speed_key = _exactly_one(em, ('speed_kmh', 'speed_mps'), em_where)
        speed = number(em, speed_key, em_where, positive=True)
        speed_kmh = speed if speed_key == 'speed_kmh' else speed * KMH_PER_MPS
        hwf = number(em, 'headwind_factor', em_where) if 'headwind_factor' in em else 0.0
        try:
            _check_headwind(hwf)
        except ValueError as err:
            msg = f'{em_where}.{err}'
            raise FlightPlanError(msg) from err
        eq1 = eq1_power_w(vehicle, speed_kmh=speed_kmh, payload_kg=payload)
        power = cruise_power_w(vehicle, speed_kmh=speed_kmh, payload_kg=payload)
        note = (f'cruise, paper 000 eq 1: m = {mass:g} kg, v = {speed_kmh:g} km/h, '
                f'r = {vehicle.lift_to_drag:g}, eta = {vehicle.efficiency:g}, '
                f'P_elec = {vehicle.electronics_w:g} W -> {eq1:.1f} W')
        if power > eq1:
            note += (f', floored at {vehicle.cruise_min_hover_fraction:g} x hover power '
                     f'-> {power:.1f} W')
        if duration_key == 'distance_km':
            distance = number(leg, 'distance_km', where, positive=True)
            duration = distance / (speed_kmh * (1.0 - hwf)) * 3600.0
            note += (f'; {distance:g} km at a ground speed of {speed_kmh * (1.0 - hwf):g} km/h '
                     f'(HWF {hwf:g}) -> {duration:.1f} s')
    elif mode == 'hover':
        power = hover_power_w(vehicle, payload_kg=payload)
        note = (f'hover, momentum theory: m = {mass:g} kg, A = {vehicle.rotor_area_m2:.4g} m^2, '
                f'rho = {vehicle.air_density_kg_m3:g}, eta = {vehicle.efficiency:g}, '
                f'+ P_elec {vehicle.electronics_w:g} W -> {power:.1f} W')
    else:
        rate_key = 'climb_rate_mps' if mode == 'climb' else 'descent_rate_mps'
        if rate_key not in em:
            msg = f'{em_where}.{rate_key} is needed for mode {mode!r}'
            raise FlightPlanError(msg)
        rate = number(em, rate_key, em_where, positive=True)
        if mode == 'climb':
            power = climb_power_w(vehicle, climb_rate_mps=rate, payload_kg=payload)
            note = (f'climb at {rate:g} m/s, momentum theory: m = {mass:g} kg, '
                    f'A = {vehicle.rotor_area_m2:.4g} m^2, eta = {vehicle.efficiency:g}, '
                    f'+ P_elec {vehicle.electronics_w:g} W -> {power:.1f} W')
        else:
            power = descent_power_w(vehicle, payload_kg=payload)
            note = (f'descent at {rate:g} m/s: hover power (vortex-ring state), m = {mass:g} kg '
                    f'-> {power:.1f} W')
        if duration_key == 'height_m':
            height = number(leg, 'height_m', where, positive=True)
            duration = height / rate
            note += f'; {height:g} m at {rate:g} m/s -> {duration:.1f} s'
    if duration_key == 'duration_s':
        duration = number(leg, 'duration_s', where, positive=True)
    if share != 1.0:
        note += f'; x power_share {share:g}'
    return FlightLeg(duration_s=duration, kind=KIND_POWER, value=power * share, name=name,
                     note=note)


def _leg(leg: Any, k: int, vehicle_defaults: dict[str, Any]) -> FlightLeg:
    where = f'legs[{k}]'
    if not isinstance(leg, dict):
        msg = f'{where} must be a mapping, got {type(leg).__name__}'
        raise FlightPlanError(msg)
    reject_unknown(leg, _LEG_KEYS, where)
    name = str(leg.get('name', f'leg{k}'))
    note = str(leg.get('note', '')).strip()
    load_key = _exactly_one(leg, ('power_w', 'current_a', 'energy_model'), where)
    if load_key == 'energy_model':
        built = _energy_leg(leg, vehicle_defaults, where, name)
        return replace(built, note=f'{note}; {built.note}' if note else built.note)
    for key in ('distance_km', 'height_m'):
        if key in leg:
            msg = f'{where}.{key} applies to energy_model legs only; give duration_s'
            raise FlightPlanError(msg)
    if 'duration_s' not in leg:
        msg = f'{where}.duration_s is missing'
        raise FlightPlanError(msg)
    duration = number(leg, 'duration_s', where, positive=True)
    value = number(leg, load_key, where, nonnegative=True)
    kind = KIND_POWER if load_key == 'power_w' else KIND_CURRENT
    return FlightLeg(duration_s=duration, kind=kind, value=value, name=name, note=note)


def _text(value: Any) -> str:
    if isinstance(value, list):
        return '\n'.join(str(v).strip() for v in value)
    return '' if value is None else str(value).strip()


def flight_plan_from_dict(data: Any, *, origin: str = '<dict>') -> FlightPlan:
    """Build a validated `FlightPlan` from the parsed YAML of a flight-plan file.

    Errors are `FlightPlanError`s that name `origin`, the leg index and the key.
    """
    try:
        if not isinstance(data, dict):
            msg = f'a flight plan must be a YAML mapping, got {type(data).__name__}'
            raise FlightPlanError(msg)
        reject_unknown(data, _TOP_KEYS, '')
        vehicle_section = data.get('vehicle', {})
        if not isinstance(vehicle_section, dict):
            msg = f'vehicle must be a mapping, got {type(vehicle_section).__name__}'
            raise FlightPlanError(msg)
        reject_unknown(vehicle_section, _VEHICLE_KEYS, 'vehicle')
        vehicle_defaults = _vehicle(vehicle_section, 'vehicle')
        if 'mass_kg' in vehicle_defaults:       # a complete vehicle: check it up front
            try:
                Vehicle(**vehicle_defaults)
            except ValueError as err:
                msg = f'vehicle: {err}'
                raise FlightPlanError(msg) from err
        legs = data.get('legs')
        if not isinstance(legs, list) or not legs:
            msg = f'legs must be a non-empty list of legs, got {legs!r}'
            raise FlightPlanError(msg)
        built = tuple(_leg(leg, k, vehicle_defaults) for k, leg in enumerate(legs))
        uncertainty = (number(data, 'uncertainty', 'plan') if 'uncertainty' in data else 0.3)
        after = data.get('after_last_leg', 'repeat')
        return FlightPlan(legs=built, uncertainty=uncertainty, after_last_leg=after,
                          name=str(data.get('name', '')),
                          source=_text(data.get('source')))
    except (ValueError, TypeError) as err:
        msg = f'flight plan {origin}: {err}'
        raise FlightPlanError(msg) from err


def load_flight_plan(path: str | Path) -> FlightPlan:
    """Read and validate a flight-plan YAML file (read with the limits of `yaml_files`)."""
    file = Path(path)
    try:
        data = read_yaml_file(file, what='flight plan')
    except YamlFileError as err:
        raise FlightPlanError(str(err)) from None
    return flight_plan_from_dict(data, origin=repr(str(file)))
