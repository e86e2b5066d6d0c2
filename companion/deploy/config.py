"""The companion's config file on the boat (TOML, ``/etc/uanoa/companion.toml``), see docs/deployment.md.

``load_config(path)`` reads and validates it into a frozen ``DeployConfig``; every problem raises
``ConfigError`` with the file, the ``[section] key`` and what to write instead. ``to_toml(cfg)`` writes
the normalised file that ``uanoa-deploy install`` puts on the boat (every key, defaults filled in,
paths absolute), so installing the same input twice writes the same bytes.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from companion.help_format import STALE_RANGE_S
from companion.link import baud_problem, connection_problem, serial_device
from policies.base import POLICY_NAMES

LEARNED_POLICIES = ("uanoa", "dqn")


class ConfigError(ValueError):
    """A config file that cannot be used; the message names the file, the key and the fix."""


@dataclass(frozen=True)
class Key:
    """One config key: its field in DeployConfig, Python type, default (None = optional), one-line doc."""

    section: str
    name: str
    field: str
    kind: type
    default: Any
    doc: str
    required: bool = False


SCHEMA: tuple[Key, ...] = (
    Key("link", "connection", "connection", str, None,
        "pymavlink connection string: a serial device (/dev/ttyUSB0, /dev/serial/by-id/...), "
        "tcp:HOST:PORT or udpin:0.0.0.0:PORT", required=True),
    Key("link", "baud", "baud", int, 921600, "serial baud rate; must match the autopilot's SERIALn_BAUD "
                                              "(921 there = 921600 here)"),
    Key("link", "signing_key", "signing_key", str, None,
        "MAVLink 2 signing key file (32 raw bytes, or a passphrase line hashed with SHA-256 as MAVProxy does); "
        "the autopilot must hold the same key; default: no signing"),
    Key("link", "require_signing", "require_signing", bool, False,
        "with signing_key: ignore every unsigned or wrongly signed message from the autopilot"),
    Key("vehicle", "sysid", "vehicle_sysid", int, 1, "the autopilot's SYSID_THISMAV"),
    Key("vehicle", "compid", "vehicle_compid", int, 1, "the autopilot's component id (1 = MAV_COMP_ID_AUTOPILOT1)"),
    Key("companion", "sysid", "companion_sysid", int, 255,
        "sysid the companion sends as; the autopilot obeys RC overrides only if SYSID_MYGCS equals it"),
    Key("companion", "compid", "companion_compid", int, 191, "component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)"),
    Key("companion", "dry_run", "dry_run", bool, False,
        "shadow mode: run the policy and log its decisions, never send RC overrides"),
    Key("policy", "name", "policy", str, "uanoa", "one of " + ", ".join(POLICY_NAMES)),
    Key("policy", "checkpoint", "checkpoint", str, None,
        "checkpoint (.pt from uanoa-train) or TorchScript file (uanoa-deploy export) for uanoa/dqn; "
        "default: the shipped policies/pretrained/{name}.pt"),
    Key("policy", "cruise_throttle_pct", "cruise_throttle_pct", float, None,
        "throttle (%) while steering, 0 < x <= 100; default: the vehicle's CRUISE_THROTTLE"),
    Key("policy", "max_range_m", "max_range_m", float, None,
        "the rangefinder's reach (m) where it is short of the range the policy was trained on, which the "
        "companion otherwise refuses; the policy then reads ranges it never saw in training"),
    Key("failsafe", "sensor_stale_s", "sensor_stale_s", float, 0.5,
        "rangefinder older than this (s): rudder amidships, HOLD, channels released"),
    Key("failsafe", "position_stale_s", "position_stale_s", float, 0.5,
        "position older than this (s): the same failsafe"),
    Key("log", "folder", "log_folder", str, None, "folder for the companion's log files; default: journald only"),
    Key("service", "user", "service_user", str, "uanoa", "system user the service runs as"),
    Key("service", "restart_sec", "restart_sec", float, 2.0, "pause (s) before systemd restarts a failed companion"),
    Key("service", "exec", "exec_path", str, None,
        "absolute path of uanoa-companion; default: the one installed beside this Python"),
)
SECTIONS = tuple(dict.fromkeys(k.section for k in SCHEMA))

SYSID_RANGE = (1, 255)


@dataclass(frozen=True)
class DeployConfig:
    """A validated companion config (fields as SCHEMA; paths absolute)."""

    connection: str
    baud: int = 921600
    vehicle_sysid: int = 1
    vehicle_compid: int = 1
    companion_sysid: int = 255
    companion_compid: int = 191
    dry_run: bool = False
    policy: str = "uanoa"
    checkpoint: str | None = None
    cruise_throttle_pct: float | None = None
    sensor_stale_s: float = 0.5
    position_stale_s: float = 0.5
    log_folder: str | None = None
    service_user: str = "uanoa"
    restart_sec: float = 2.0
    exec_path: str | None = None
    signing_key: str | None = None
    require_signing: bool = False
    max_range_m: float | None = None

    @property
    def serial_device(self) -> str | None:
        """The serial device path (``/dev/ttyUSB0``), or None for a network link."""
        return serial_device(self.connection)


def _where(path: str | Path, key: Key | None = None, section: str | None = None) -> str:
    if key is not None:
        return f"{path}: [{key.section}] {key.name}"
    return f"{path}: [{section}]" if section else str(path)


def _suggest(word: str, choices) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _typed(path, key: Key, value: Any) -> Any:
    """``value`` as ``key.kind``, or ConfigError."""
    want = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}[key.kind]
    ok = (isinstance(value, bool) if key.kind is bool else
          isinstance(value, int) and not isinstance(value, bool) if key.kind is int else
          isinstance(value, (int, float)) and not isinstance(value, bool) if key.kind is float else
          isinstance(value, str))
    if not ok:
        example = {int: "1", float: "0.5", bool: "false", str: '"text"'}[key.kind]
        raise ConfigError(f"{_where(path, key)} = {value!r} must be {want}, e.g. {key.name} = {example}")
    return float(value) if key.kind is float else value


def parse_config(data: dict[str, Any], path: str | Path = "<config>", base_dir: Path | None = None) -> DeployConfig:
    """Validate the parsed TOML ``data``; relative paths are taken from ``base_dir`` (the file's folder)."""
    by_section: dict[str, dict[str, Key]] = {}
    for k in SCHEMA:
        by_section.setdefault(k.section, {})[k.name] = k
    values: dict[str, Any] = {}
    for section, table in data.items():
        if section not in by_section:
            raise ConfigError(f"{path}: unknown section [{section}]{_suggest(section, SECTIONS)}; "
                              f"sections are {', '.join(f'[{s}]' for s in SECTIONS)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: {section} must be a [{section}] table, not a value")
        for name, value in table.items():
            key = by_section[section].get(name)
            if key is None:
                raise ConfigError(f"{_where(path, section=section)}: unknown key {name!r}"
                                  f"{_suggest(name, by_section[section])}; [{section}] takes "
                                  f"{', '.join(by_section[section])}")
            values[key.field] = _typed(path, key, value)
    for k in SCHEMA:
        if k.required and k.field not in values:
            raise ConfigError(f"{path}: [{k.section}] {k.name} is missing; add it: {k.doc}")
    keys = {k.field: k for k in SCHEMA}
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()

    def fail(field: str, value: Any, why: str) -> ConfigError:
        return ConfigError(f"{_where(path, keys[field])} = {value!r}: {why}")

    # link
    conn = values["connection"].strip()
    if not conn:
        raise fail("connection", conn, "empty; write e.g. connection = \"/dev/ttyUSB0\"")
    problem = connection_problem(conn)
    if problem:
        raise fail("connection", conn, problem)
    device = serial_device(conn)
    if device is not None:
        if not device.startswith("/dev/"):
            raise fail("connection", conn, "expected a serial device under /dev/ (e.g. \"/dev/ttyUSB0\") or "
                                           "tcp:HOST:PORT, udpin:0.0.0.0:PORT, udpout:HOST:PORT")
        if "," in conn:
            conn_baud = int(conn.split(",", 1)[1])  # a number: connection_problem checked it
            if "baud" in values and values["baud"] != conn_baud:
                raise fail("connection", conn, f"gives baud {conn_baud} but [link] baud = {values['baud']}; "
                                               "give it once")
            values["baud"] = conn_baud
            conn = device
    values["connection"] = conn
    baud = values.get("baud", keys["baud"].default)
    problem = baud_problem(baud)
    if problem:
        raise fail("baud", baud, problem)

    # signing
    if "signing_key" in values:
        key_path = Path(values["signing_key"]).expanduser()
        values["signing_key"] = str(key_path if key_path.is_absolute() else (base_dir / key_path).resolve())
    elif values.get("require_signing"):
        raise fail("require_signing", True, "needs [link] signing_key = \"/etc/uanoa/signing.key\" (the key the "
                                            "autopilot signs with)")

    # identities
    for field in ("vehicle_sysid", "companion_sysid", "vehicle_compid", "companion_compid"):
        v = values.get(field, keys[field].default)
        if not SYSID_RANGE[0] <= v <= SYSID_RANGE[1]:
            raise fail(field, v, "MAVLink ids are 1..255 (0 is broadcast)")
    if (values.get("companion_sysid", 255), values.get("companion_compid", 191)) == \
            (values.get("vehicle_sysid", 1), values.get("vehicle_compid", 1)):
        raise fail("companion_compid", values.get("companion_compid", 191),
                   "the companion would have the vehicle's own sysid/compid; use compid = 191")

    # policy
    policy = values.get("policy", "uanoa")
    if policy not in POLICY_NAMES:
        raise fail("policy", policy, f"unknown policy{_suggest(policy, POLICY_NAMES)}; choose one of "
                                     f"{', '.join(POLICY_NAMES)}")
    if "checkpoint" in values:
        if policy not in LEARNED_POLICIES:
            raise fail("checkpoint", values["checkpoint"], f"policy {policy!r} needs no checkpoint; remove the key "
                                                           "or choose name = \"uanoa\" / \"dqn\"")
        ckpt = Path(values["checkpoint"]).expanduser()
        values["checkpoint"] = str(ckpt if ckpt.is_absolute() else (base_dir / ckpt).resolve())
    if "cruise_throttle_pct" in values:
        v = values["cruise_throttle_pct"]
        if not (math.isfinite(v) and 0 < v <= 100):
            raise fail("cruise_throttle_pct", v, "must be in (0, 100] percent; remove it to use the vehicle's "
                                                 "CRUISE_THROTTLE")
    if "max_range_m" in values and not (math.isfinite(values["max_range_m"]) and values["max_range_m"] > 0):
        raise fail("max_range_m", values["max_range_m"], "must be a reach in metres above 0; remove it to use "
                                                         "the range the policy was trained on")
    for field in ("sensor_stale_s", "position_stale_s"):
        v = values.get(field, keys[field].default)
        if not (math.isfinite(v) and STALE_RANGE_S[0] <= v <= STALE_RANGE_S[1]):
            raise fail(field, v, f"must be {STALE_RANGE_S[0]}..{STALE_RANGE_S[1]} s (0.5 s is the tested value)")

    # log, service
    for field in ("log_folder", "exec_path"):
        if field in values and not Path(values[field]).is_absolute():
            raise fail(field, values[field], "must be an absolute path (the service starts in /)")
    if any(c.isspace() for c in values.get("log_folder", "")):  # systemd's LogsDirectory= splits at whitespace
        raise fail("log_folder", values["log_folder"],
                   "must have no spaces (systemd splits it there), e.g. \"/var/log/uanoa\"")
    user = values.get("service_user", "uanoa")
    if not user or not all(c.isalnum() or c in "_-" for c in user) or user[0].isdigit() or user == "root":
        raise fail("service_user", user, "must be a plain system user name other than root, e.g. \"uanoa\"")
    v = values.get("restart_sec", 2.0)
    if not (math.isfinite(v) and 0 < v <= 600):
        raise fail("restart_sec", v, "must be in (0, 600] s, e.g. 2")
    return DeployConfig(**values)


def load_config(path: str | Path) -> DeployConfig:
    """Read and validate a config file (ConfigError on any problem)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist; start from the example in docs/deployment.md") \
            from None
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    return parse_config(data, path, path.resolve().parent)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_toml(cfg: DeployConfig, header: str = "") -> str:
    """The normalised config file: every section, set keys as values, unset optional keys as comments."""
    lines = [f"# {h}".rstrip() for h in header.splitlines()]
    for section in SECTIONS:
        lines += ["", f"[{section}]"]
        for k in (k for k in SCHEMA if k.section == section):
            value = getattr(cfg, k.field)
            if value is None:
                lines.append(f"# {k.name} =   # {k.doc}")
            else:
                lines.append(f"{k.name} = {_toml_value(value)}   # {k.doc}")
    return "\n".join(lines).lstrip("\n") + "\n"


def config_fields() -> list[str]:
    return [f.name for f in fields(DeployConfig)]
