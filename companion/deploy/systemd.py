"""The companion as a systemd service: unit-name escaping, the companion's command line, the unit text.

Escaping follows systemd's ``unit_name_path_escape`` (src/basic/unit-name.c; ``systemd-escape --path``):
the path is simplified (repeated ``/`` and ``.`` components dropped, ``..`` refused), leading and trailing
``/`` removed, each ``/`` becomes ``-``, and every byte outside ``[A-Za-z0-9:_.]`` (``-`` and ``\\``
included), as well as a leading ``.``, becomes ``\\xNN`` (lower-case hex). ``/`` alone is ``-``.
The serial device's unit is then ``<escaped>.device`` (udev tags tty devices for systemd, also
``/dev/serial/by-id/...`` links).
"""

from __future__ import annotations

import string
import sys
from pathlib import Path

from companion.deploy.config import DeployConfig

UNIT_NAME = "uanoa-companion.service"
CONFIG_PATH = "/etc/uanoa/companion.toml"
UNIT_PATH = f"/etc/systemd/system/{UNIT_NAME}"
SYSUSERS_PATH = "/etc/sysusers.d/uanoa.conf"
EXIT_CONFIG_ERROR = 2
"""``uanoa-companion`` exits 2 when the policy cannot load and argparse exits 2 on bad options: restarting
cannot help, so the unit does not (RestartPreventExitStatus)."""
_VALID = set(string.ascii_letters + string.digits + ":_.")


def escape_path(path: str) -> str:
    """``systemd-escape --path PATH``: ``/dev/ttyACM0`` -> ``dev-ttyACM0``."""
    parts = [p for p in path.split("/") if p not in ("", ".")]
    if ".." in parts:
        raise ValueError(f"{path!r}: '..' is not allowed in a unit path (systemd refuses it)")
    if not parts:
        return "-"
    out = []
    for i, byte in enumerate("/".join(parts).encode()):
        c = chr(byte)
        if c == "/":
            out.append("-")
        elif c in _VALID and not (i == 0 and c == "."):
            out.append(c)
        else:
            out.append(f"\\x{byte:02x}")
    return "".join(out)


def device_unit(device: str) -> str:
    """The systemd device unit of a device node: ``/dev/ttyUSB0`` -> ``dev-ttyUSB0.device``."""
    return escape_path(device) + ".device"


_PLAIN = set(string.ascii_letters + string.digits + "_./:,=@+-")


def quote_arg(arg: str) -> str:
    """One ExecStart argument: double-quoted when needed; ``%`` and ``$`` doubled (systemd.service(5))."""
    text = str(arg).replace("%", "%%").replace("$", "$$")
    if text and set(text) <= _PLAIN:
        return text
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def default_exec() -> str:
    """``uanoa-companion`` beside the running interpreter (the same virtual environment)."""
    return str(Path(sys.executable).parent / "uanoa-companion")


def _companion_options() -> set[str]:
    """Option strings the installed ``uanoa-companion`` accepts."""
    from companion.cli import build_parser

    return set(build_parser()._option_string_actions)


# Options that need a ``uanoa-companion`` flag which may not exist yet: (field, flag, value the companion
# uses when the flag is absent, whether leaving it out can change how the boat is driven).
HOOKED_OPTIONS = (
    ("dry_run", "--dry-run", False, True),
    ("cruise_throttle_pct", "--cruise-throttle", None, True),
    ("max_range_m", "--max-range", None, True),
    ("sensor_stale_s", "--sensor-stale", 0.5, True),
    ("position_stale_s", "--position-stale", 0.5, True),
    ("companion_compid", "--compid", 191, True),
    ("signing_key", "--signing-key", None, True),
    ("require_signing", "--require-signing", False, True),
    ("log_folder", "--log-dir", None, False),
    ("vehicle_sysid", "--target-system", None, False),
    ("vehicle_compid", "--target-component", None, False),
)


CACHE_DIRECTORY = "uanoa"
"""Under /var/cache, made by systemd for the service user (CacheDirectory=): numba's cache goes there."""
SERVICE_NICE = -10
"""systemd's Nice= for the service: its decisions before the rest of the computer's work (nice 0)."""


class UnsupportedOption(ValueError):
    """The config asks for something the installed companion has no option for."""


def companion_argv(cfg: DeployConfig, options: set[str] | None = None) -> list[str]:
    """The companion's command line (without the executable) for ``cfg``.

    ``options``: the flags ``uanoa-companion`` accepts (default: read from ``companion.cli``). A config value
    whose flag is missing is left out when the companion's own behaviour is the same (or only its log
    destination differs), and raises UnsupportedOption when leaving it out would drive the boat differently.
    """
    options = _companion_options() if options is None else options
    argv = ["--connect", cfg.connection]
    if cfg.serial_device is not None:
        argv += ["--baud", str(cfg.baud)]
    argv += ["--sysid", str(cfg.companion_sysid), "--policy", cfg.policy]
    if cfg.checkpoint:
        argv += ["--checkpoint", cfg.checkpoint]
    for field, flag, absent, matters in HOOKED_OPTIONS:
        value = getattr(cfg, field)
        if flag in options:
            if isinstance(value, bool):
                argv += [flag] if value else []
            elif value is not None:
                argv += [flag, f"{value:g}" if isinstance(value, float) else str(value)]
        elif matters and value != absent:
            raise UnsupportedOption(f"{field} = {value!r} needs `uanoa-companion {flag}`, which this version does "
                                    f"not have; remove the key (the companion then uses {absent!r}) or update "
                                    "the companion")
    return argv


def render_unit(cfg: DeployConfig, exec_path: str, argv: list[str], options: set[str] | None = None,
                config_path: str = CONFIG_PATH) -> str:
    """The text of ``uanoa-companion.service``."""
    options = _companion_options() if options is None else options
    device = cfg.serial_device
    unit = ["[Unit]", "Description=UANOA companion: USV obstacle avoidance over MAVLink (RC override)"]
    if device is not None:
        dev = device_unit(device)
        unit += [f"# start when {device} appears, stop when it goes", f"BindsTo={dev}", f"After={dev}"]
    else:
        unit += ["Wants=network-online.target", "After=network-online.target"]
    unit += ["StartLimitIntervalSec=0"]
    service = ["[Service]", "Type=simple", f"User={cfg.service_user}", f"Group={cfg.service_user}"]
    if device is not None:
        service.append("SupplementaryGroups=dialout")
    service += [f"ExecStart={' '.join(quote_arg(a) for a in [exec_path, *argv])}",
                "Restart=on-failure", f"RestartSec={cfg.restart_sec:g}",
                f"RestartPreventExitStatus={EXIT_CONFIG_ERROR}",
                "# SIGTERM: the companion releases the RC channels before it exits",
                "KillSignal=SIGTERM", "TimeoutStopSec=5",
                "Environment=PYTHONUNBUFFERED=1 OMP_NUM_THREADS=1",
                "# the companion's decisions before the computer's other work (docs/deployment.md)",
                f"Nice={SERVICE_NICE}",
                "# numba's compiled kernels: the service user cannot write beside a root-owned install",
                f"CacheDirectory={CACHE_DIRECTORY}", f"Environment=NUMBA_CACHE_DIR=/var/cache/{CACHE_DIRECTORY}/numba",
                "NoNewPrivileges=yes", "ProtectSystem=full"]
    if cfg.log_folder:
        log_dir = Path(cfg.log_folder)
        if log_dir.is_relative_to("/var/log") and log_dir != Path("/var/log"):
            service.append(f"LogsDirectory={log_dir.relative_to('/var/log')}")
        else:
            service.append(f"ReadWritePaths=-{quote_arg(str(log_dir))}")
        if "--log-dir" not in options:  # the companion logs to stderr only: let systemd write the file
            log_file = quote_arg(str(log_dir / "companion.log"))
            service += [f"StandardOutput=append:{log_file}", f"StandardError=append:{log_file}"]
    install = ["[Install]", "WantedBy=multi-user.target" + (f" {device_unit(device)}" if device else "")]
    header = [f"# Written by uanoa-deploy install from {config_path}; change that file and rerun",
              "# uanoa-deploy install --force rather than editing this one."]
    return "\n".join(header + [""] + unit + [""] + service + [""] + install) + "\n"


def render_sysusers(cfg: DeployConfig) -> str:
    """sysusers.d(5) entry: the system user (no login, no home) and its membership of dialout."""
    u = cfg.service_user
    return (f"# uanoa-deploy: the user the companion runs as; `systemd-sysusers` creates it\n"
            f'u {u} - "UANOA companion" - -\n'
            f"m {u} dialout\n")


def enable_commands() -> list[str]:
    """What to run after installing (printed by ``uanoa-deploy install``)."""
    return ["sudo systemd-sysusers", "sudo systemctl daemon-reload", f"sudo systemctl enable --now {UNIT_NAME}",
            f"journalctl -u {UNIT_NAME} -f"]
