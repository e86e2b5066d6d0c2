"""Parameter store: the table of parameters, typed values, and ArduPilot ``.parm`` file read/write.

Names, types and defaults follow ArduPilot Rover 4.5 (Rover/Parameters.cpp and the libraries) where
the parameter exists there; ``SIM_*`` entries belong to the simulator. The steering gains (ATC_STR_*)
keep ArduPilot's names but are this simulator's controller, tuned on the Viknes 830 model for a 90°
heading step (within 3° after about 6 s, no overshoot, at 5 m/s with sim.boat's 1.5 kN rudder).

Values travel as floats (MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT) and are coerced to the declared type on
every set: integers are rounded and clamped to the type range, REAL32 values rounded to float32.

Like ArduPilot SITL's eeprom.bin, values set over MAVLink are kept across restarts: with a file, every
accepted set rewrites it (atomically). The file holds ``NAME,VALUE`` lines (``#`` comments); whitespace
separated lines (MAVProxy's ``param save``) are read too.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.atomic_file import write_text_atomic
from sim.boat import CRUISE_SPEED_MPS, BoatParams
from sim.geodesy import DEFAULT_ORIGIN
from sim.mavlink.streams import GROUP_DEFAULT_HZ, SR_CHANNELS, SR_SUFFIX, rate_param

log = logging.getLogger(__name__)

# MAV_PARAM_TYPE
UINT8, INT8, UINT16, INT16, UINT32, INT32, REAL32 = 1, 2, 3, 4, 5, 6, 9
_INT_RANGES = {UINT8: (0, 255), INT8: (-128, 127), UINT16: (0, 65535), INT16: (-32768, 32767),
               UINT32: (0, 4294967295), INT32: (-2147483648, 2147483647)}


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (≤ 16 chars), default, MAV_PARAM_TYPE, optional range, one-line doc."""

    name: str
    default: float
    ptype: int = REAL32
    low: float | None = None
    high: float | None = None
    doc: str = ""


def _cruise_throttle_pct() -> float:
    return round(100.0 * BoatParams().throttle_for_speed(CRUISE_SPEED_MPS), 2)


def default_params() -> list[ParamDef]:
    """The simulator's parameter table."""
    rc = []
    for ch in (1, 2, 3, 4, 8):
        rc += [ParamDef(f"RC{ch}_MIN", 1000, INT16, 800, 2200, "RC min PWM (µs)"),
               ParamDef(f"RC{ch}_TRIM", 1500, INT16, 800, 2200, "RC trim PWM (µs)"),
               ParamDef(f"RC{ch}_MAX", 2000, INT16, 800, 2200, "RC max PWM (µs)"),
               ParamDef(f"RC{ch}_DZ", 30, INT16, 0, 200, "RC dead zone (µs)"),
               ParamDef(f"RC{ch}_REVERSED", 0, INT8, 0, 1, "RC reversed")]
    # stream rates of each MAVLink channel (GCS_MAVLINK_Parameters: AP_Int16, 0-50 Hz, Rover's default 1)
    streams = [ParamDef(rate_param(ch, sid), GROUP_DEFAULT_HZ, INT16, 0, 50, f"channel {ch} {suffix} stream rate (Hz)")
               for ch in range(SR_CHANNELS) for sid, suffix in SR_SUFFIX.items()]
    o = DEFAULT_ORIGIN
    return rc + streams + [
        ParamDef("FRAME_CLASS", 2, INT8, 0, 3, "frame class: 2 = boat"),
        ParamDef("FRAME_TYPE", 0, INT8, 0, 10, "frame type"),
        ParamDef("SYSID_THISMAV", 1, INT16, 1, 255, "vehicle MAVLink system id (at next start)"),
        ParamDef("SYSID_MYGCS", 255, INT16, 1, 255, "GCS system id: RC overrides only from it"),
        ParamDef("RC_OVERRIDE_TIME", 3.0, REAL32, -1, 120, "RC override timeout (s), 0 off, -1 never"),
        ParamDef("RC_OPTIONS", 0, INT32, 0, 2 ** 31 - 1, "RC options bitmask: bit 1 (2) ignores MAVLink overrides"),
        ParamDef("RCMAP_ROLL", 1, INT8, 1, 16, "steering channel"),
        ParamDef("RCMAP_THROTTLE", 3, INT8, 1, 16, "throttle channel"),
        ParamDef("MODE_CH", 8, INT8, 0, 16, "mode switch channel (not simulated)"),
        # Rover's six mode-switch positions (Rover/Parameters.cpp); defaults as a pilot would set a
        # boat up: MANUAL on the first and last positions, HOLD, AUTO and RTL between.
        *[ParamDef(f"MODE{i}", m, INT8, 0, 16, f"flight mode of switch position {i}")
          for i, m in enumerate((0, 4, 10, 11, 4, 0), start=1)],
        ParamDef("INITIAL_MODE", 0, INT8, 0, 16, "mode after initialising"),
        ParamDef("FS_THR_ENABLE", 1, INT8, 0, 2, "radio failsafe: 0 off, 1 on, 2 on but AUTO continues its mission"),
        ParamDef("FS_THR_VALUE", 910, INT16, 800, 2200, "throttle PWM below which the radio failed"),
        ParamDef("FS_TIMEOUT", 1.5, REAL32, 0, 100, "failsafe delay (s)"),
        ParamDef("FS_ACTION", 2, INT8, 0, 6, "failsafe action: 0 none, 1 RTL, 2 Hold, 3 SmartRTL/RTL, 4 SmartRTL/Hold, 5 disarm, 6 Loiter"),
        ParamDef("FS_GCS_ENABLE", 0, INT8, 0, 2, "GCS failsafe (not simulated)"),
        ParamDef("ARMING_CHECK", 1, INT32, 0, 2 ** 31 - 1, "pre-arm checks: 0 none, else all"),
        ParamDef("ARMING_REQUIRE", 1, INT8, 0, 2, "throttle zero while disarmed"),
        ParamDef("CRUISE_SPEED", CRUISE_SPEED_MPS, REAL32, 0, 20, "cruise speed (m/s)"),
        ParamDef("CRUISE_THROTTLE", _cruise_throttle_pct(), REAL32, 0, 100,
                 "throttle (%) that holds CRUISE_SPEED (ArduPilot: INT8; float here for 5.00 m/s)"),
        ParamDef("WP_SPEED", 0.0, REAL32, 0, 20, "waypoint speed (m/s), 0 = CRUISE_SPEED"),
        ParamDef("WP_RADIUS", 2.0, REAL32, 0.1, 100, "waypoint reached radius (m)"),
        ParamDef("LOIT_RADIUS", 2.0, REAL32, 0.5, 100, "loiter/hold-position radius (m)"),
        ParamDef("ATC_STR_ANG_P", 0.6, REAL32, 0, 10, "heading error (rad) → turn rate (rad/s)"),
        ParamDef("ATC_STR_RAT_MAX", 20.0, REAL32, 1, 360, "turn rate limit (deg/s)"),
        ParamDef("ATC_STR_RAT_FF", 1.0, REAL32, 0, 10, "steering per turn rate (1/(rad/s)), feedforward"),
        ParamDef("ATC_STR_RAT_P", 8.0, REAL32, 0, 10, "steering per turn-rate error (1/(rad/s))"),
        ParamDef("ATC_SPEED_P", 0.2, REAL32, 0, 10, "throttle per speed error (1/(m/s))"),
        ParamDef("ACRO_TURN_RATE", 20.0, REAL32, 1, 360, "ACRO full-stick turn rate (deg/s)"),
        ParamDef("TURN_MAX_G", 0.6, REAL32, 0.1, 10, "STEERING full-stick lateral acceleration (g)"),
        ParamDef("MIS_DONE_BEHAVE", 0, INT8, 0, 3, "after the last waypoint: 0 hold"),
        ParamDef("SIM_SPEEDUP", 1.0, REAL32, 0.01, 1000, "simulation speed-up over real time"),
        ParamDef("SIM_GPS_DISABLE", 0, INT8, 0, 1, "1 = GPS reports no fix"),
        ParamDef("SIM_GPS_LCKTIME", 1.0, REAL32, 0, 600, "time (s) from boot to GPS lock"),
        ParamDef("SIM_GPS_HZ", 10, INT8, 1, 50, "GNSS/compass measurement rate (Hz)"),
        ParamDef("SIM_LASER_HZ", 10, INT8, 1, 50, "laser fan measurement rate (Hz)"),
        ParamDef("SIM_RC_FAIL", 0, INT8, 0, 2, "simulated radio: 0 ok, 1 no pulses, 2 throttle at 900"),
        ParamDef("SIM_OPOS_LAT", o.lat_deg, REAL32, -90, 90, "latitude of local (0, 0) (deg)"),
        ParamDef("SIM_OPOS_LNG", o.lon_deg, REAL32, -180, 180, "longitude of local (0, 0) (deg)"),
        ParamDef("SIM_OPOS_ALT", o.alt_m, REAL32, -1000, 10000, "altitude AMSL of local (0, 0) (m)"),
        ParamDef("SIM_GOAL_MISSION", 1, INT8, 0, 1, "load the scenario goal as the mission at start"),
        ParamDef("SIM_NOISE", 1, INT8, 0, 1, "scenario sensor noise on"),
        ParamDef("SIM_ENV", 1, INT8, 0, 1, "scenario current and wave/gust disturbance on"),
        ParamDef("SIM_START_SPD", 0.0, REAL32, 0, 10, "surge speed (m/s) given at the first arming"),
    ]


def coerce(value: float, ptype: int) -> float:
    """``value`` as the parameter type holds it: float32, or for an integer type as AP_Param::set_float
    casts it (0.01 added away from zero, clamped to the type's range, then truncated: 2.7 is 2, 2.995 is 3)."""
    if ptype in _INT_RANGES:
        lo, hi = _INT_RANGES[ptype]
        return float(int(min(max(value + math.copysign(0.01, value), lo), hi)))
    return float(np.float32(value))


def format_value(value: float, ptype: int) -> str:
    """Shortest text that reads back to the same typed value."""
    if ptype in _INT_RANGES:
        return str(int(value))
    return np.format_float_positional(np.float32(value), trim="-")


def read_parm_file(path: str | Path) -> dict[str, float]:
    """``NAME,VALUE`` or ``NAME VALUE`` lines → dict; raises ValueError naming the bad line."""
    out: dict[str, float] = {}
    for lineno, raw in enumerate(Path(path).read_text().splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < 2:
            raise ValueError(f"{path}:{lineno}: expected NAME,VALUE, got {raw!r}")
        try:
            out[parts[0].upper()] = float(parts[1])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: value of {parts[0]} is not a number: {parts[1]!r}") from None
    return out


def write_parm_file(path: str | Path, values: list[tuple[str, str]], header: str = "") -> None:
    """Write ``NAME,VALUE`` lines atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "".join(f"# {h}\n" for h in header.splitlines()) + "".join(f"{n},{v}\n" for n, v in values)
    write_text_atomic(path, text)


class ParamStore:
    """Typed parameter values with stable indices (sorted by name) and optional file persistence."""

    def __init__(self, defs: list[ParamDef] | None = None, path: str | Path | None = None) -> None:
        defs = defs if defs is not None else default_params()
        self.defs = {d.name: d for d in sorted(defs, key=lambda d: d.name)}
        if any(len(n) > 16 for n in self.defs):
            raise ValueError("parameter names are at most 16 characters")
        self.names = list(self.defs)
        self._index = {n: i for i, n in enumerate(self.names)}
        self.values = {n: coerce(d.default, d.ptype) for n, d in self.defs.items()}
        self.path = Path(path) if path is not None else None
        self.stored: set[str] = set()  # names whose value comes from the file or a PARAM_SET

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name: str) -> bool:
        return name in self.defs

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def get(self, name: str, default: float | None = None) -> float | None:
        return self.values.get(name, default)

    def index(self, name: str) -> int:
        return self._index[name]

    def type_of(self, name: str) -> int:
        return self.defs[name].ptype

    def held_value(self, name: str, value: float) -> float:
        """``value`` as ``name`` (must exist) would hold it: clamped to its range and coerced to its type.

        Non-finite values are refused (ValueError).
        """
        d = self.defs[name]
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{name}: {value} is not a finite number")
        if d.low is not None:
            value = max(value, d.low)
        if d.high is not None:
            value = min(value, d.high)
        return coerce(value, d.ptype)

    def set(self, name: str, value: float, persist: bool = True) -> float:
        """Set ``name`` to ``value`` as ``held_value`` takes it; returns the held value. A refused value
        (ValueError) leaves the parameter as it was."""
        self.values[name] = self.held_value(name, value)
        if persist:
            self.stored.add(name)
            self.save()
        return self.values[name]

    def set_and_save_if_changed(self, values: dict[str, float]) -> list[str]:
        """Set several parameters and rewrite the file once if any held value changed (as
        AP_Param::set_and_save_ifchanged); returns the names that changed."""
        held = {n: self.held_value(n, v) for n, v in values.items()}
        changed = {n: h for n, h in held.items() if h != self.values[n]}
        self.values.update(changed)
        self.stored.update(changed)
        if changed:
            self.save()
        return list(changed)

    def load(self, path: str | Path | None = None) -> tuple[int, list[str]]:
        """Apply a .parm file; returns (values applied, warnings). Unknown names are skipped."""
        path = Path(path) if path is not None else self.path
        if path is None or not path.exists():
            return 0, []
        applied, warnings = 0, []
        for name, value in read_parm_file(path).items():
            if name not in self.defs:
                warnings.append(f"{path}: unknown parameter {name} ignored")
                continue
            try:
                self.set(name, value, persist=False)
            except ValueError as exc:
                warnings.append(f"{path}: {exc}")
                continue
            self.stored.add(name)
            applied += 1
        return applied, warnings

    def save(self) -> None:
        """Rewrite the parameter file (if any) with every stored value."""
        if self.path is None:
            return
        rows = [(n, format_value(self.values[n], self.defs[n].ptype)) for n in self.names if n in self.stored]
        write_parm_file(self.path, rows, header="UANOA simulator parameters (ArduPilot .parm format: NAME,VALUE)\n"
                                                "rewritten on every PARAM_SET; edit while the simulator is stopped")
