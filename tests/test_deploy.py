"""uanoa-deploy: config validation, systemd escaping and unit, install into a folder, TorchScript export
parity, and preflight against a real simulator process."""

from __future__ import annotations

import shlex
import shutil
import subprocess
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from companion.deploy import preflight as pf
from companion.deploy.cli import main
from companion.deploy.config import (POLICY_NAMES, SCHEMA, ConfigError, DeployConfig, load_config, parse_config,
                                     to_toml)
from companion.deploy.export import TorchScriptPolicy, default_out, is_torchscript, load_any_policy, onnx_available
from companion.deploy.install import InstallError, install, plan, unwritable
from companion.deploy.systemd import (CONFIG_PATH, SYSUSERS_PATH, UNIT_PATH, companion_argv, device_unit,
                                      escape_path, quote_arg)
from policies.agents import PRETRAINED_DIR, NetConfig, QPolicy, build_net
from policies.checkpoint import CheckpointError
from sim.sensors import SensorConfig
from sitl_helpers import SitlFactory, set_param

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
ALL_HOOKS = {"--dry-run", "--cruise-throttle", "--sensor-stale", "--position-stale", "--compid", "--log-dir",
             "--target-system", "--target-component"}


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture
def checkpoint(tmp_path):
    return QPolicy("uanoa", build_net("uanoa", NetConfig()), NetConfig()).save(tmp_path / "x.pt")


# --------------------------------------------------------------------------------------------- config
def test_minimal_config_gets_documented_defaults_and_round_trips(tmp_path):
    cfg = load_config(_write(tmp_path / "c.toml", '[link]\nconnection = "/dev/ttyUSB0"\n'))
    assert cfg == DeployConfig("/dev/ttyUSB0")
    assert (cfg.baud, cfg.companion_sysid, cfg.companion_compid, cfg.policy, cfg.dry_run) == \
        (921600, 255, 191, "uanoa", False)
    full = DeployConfig("/dev/ttyACM0", 57600, 2, 1, 42, 191, True, "dqn", "/opt/x.pt", 40.0, 0.6, 0.7,
                        "/var/log/uanoa", "boat", 3.0, "/opt/venv/bin/uanoa-companion", max_range_m=25.0)
    assert parse_config(tomllib.loads(to_toml(full, "header"))) == full
    assert "--max-range 25" in " ".join(companion_argv(full, ALL_HOOKS | {"--max-range"}))


def test_relative_checkpoint_is_taken_from_the_config_folder(tmp_path):
    text = '[link]\nconnection = "tcp:127.0.0.1:5760"\n[policy]\nname = "dqn"\ncheckpoint = "ck/d.pt"\n'
    assert load_config(_write(tmp_path / "c.toml", text)).checkpoint == str(tmp_path / "ck" / "d.pt")


@pytest.mark.parametrize("text, expected", [
    ("[link]\nbaud = 921600\n", ["[link] connection is missing"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[polcy]\nname = "uanoa"\n', ["unknown section [polcy]", "'policy'"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[policy]\nnmae = "uanoa"\n', ["[policy]", "unknown key 'nmae'", "'name'"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[companion]\nsysid = "255"\n', ["[companion] sysid", "must be an integer"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[companion]\nsysid = 300\n', ["[companion] sysid = 300", "1..255"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[vehicle]\nsysid = 0\n', ["[vehicle] sysid = 0", "1..255"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\nbaud = 921\n', ["[link] baud = 921", "shorthand for 921600"]),
    ('[link]\nconnection = "/dev/ttyUSB0,57600"\nbaud = 921600\n', ["[link] connection", "give it once"]),
    ('[link]\nconnection = "serial:///dev/ttyUSB0:921600"\n', ["MAVSDK URL", '"/dev/ttyUSB0,921600"']),
    ('[link]\nconnection = "ttyUSB0"\n', ["[link] connection", "/dev/"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[policy]\nname = "uanao"\n', ["[policy] name", "'uanoa'"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[policy]\nname = "gap"\ncheckpoint = "a.pt"\n',
     ["[policy] checkpoint", "needs no checkpoint"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[policy]\ncruise_throttle_pct = 0\n',
     ["[policy] cruise_throttle_pct = 0", "CRUISE_THROTTLE"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[failsafe]\nsensor_stale_s = 0.05\n',
     ["[failsafe] sensor_stale_s", "0.2..5"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[failsafe]\nposition_stale_s = true\n',
     ["[failsafe] position_stale_s", "must be a number"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[log]\nfolder = "logs"\n', ["[log] folder", "absolute path"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[log]\nfolder = "/var/log/uanoa logs"\n', ["[log] folder", "no spaces"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[companion]\ndry_run = "yes"\n', ["[companion] dry_run", "true or false"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[service]\nuser = "root"\n', ["[service] user", "other than root"]),
    ('[link]\nconnection = "/dev/ttyUSB0"\n[companion]\nsysid = 1\ncompid = 1\n', ["[companion] compid", "191"]),
    ('[link\nconnection = 1\n', ["not valid TOML"]),
])
def test_config_errors_name_the_key_and_the_fix(tmp_path, text, expected):
    with pytest.raises(ConfigError) as err:
        load_config(_write(tmp_path / "bad.toml", text))
    msg = str(err.value)
    assert str(tmp_path / "bad.toml") in msg
    for part in expected:
        assert part in msg, msg


def test_missing_config_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")


def test_policy_names_and_defaults_agree_with_the_companion():
    from companion.controller import CompanionConfig

    cc = CompanionConfig()
    ours = DeployConfig("x")
    assert ours.sensor_stale_s == getattr(cc, "sensor_stale_s", getattr(cc, "stale_s", None))
    assert ours.position_stale_s == getattr(cc, "position_stale_s", getattr(cc, "stale_s", None))


def test_every_config_key_is_documented():
    doc = (REPO / "docs" / "deployment.md").read_text()
    for key in SCHEMA:
        assert f"[{key.section}]" in doc and f"`{key.name}`" in doc, f"[{key.section}] {key.name} undocumented"


# -------------------------------------------------------------------------------------------- systemd
@pytest.mark.parametrize("path, escaped", [
    ("/dev/ttyUSB0", "dev-ttyUSB0"),
    ("/dev/ttyACM0", "dev-ttyACM0"),
    ("/dev/serial/by-id/usb-X", "dev-serial-by\\x2did-usb\\x2dX"),
    ("/dev/serial/by-id/usb-ArduPilot_Pixhawk1_1E003B000851-if00",
     "dev-serial-by\\x2did-usb\\x2dArduPilot_Pixhawk1_1E003B000851\\x2dif00"),
    ("//dev//./ttyAMA0/", "dev-ttyAMA0"),
    ("/", "-"),
    ("/dev/my port", "dev-my\\x20port"),
    ("/.hidden/a\\b", "\\x2ehidden-a\\x5cb"),
    ("/dev/tty€", "dev-tty\\xe2\\x82\\xac"),
])
def test_systemd_path_escaping(path, escaped):
    assert escape_path(path) == escaped
    tool = shutil.which("systemd-escape")
    if tool:  # the reference implementation, where this machine has it
        assert subprocess.run([tool, "--path", path], capture_output=True, text=True, check=True).stdout.strip() \
            == escaped


def test_device_unit_and_bad_paths():
    assert device_unit("/dev/ttyACM0") == "dev-ttyACM0.device"
    with pytest.raises(ValueError, match=r"\.\."):
        escape_path("/dev/../etc")


def test_exec_arguments_are_quoted_for_systemd():
    assert quote_arg("/dev/ttyUSB0") == "/dev/ttyUSB0"
    assert quote_arg("/opt/my models/50%.pt") == '"/opt/my models/50%%.pt"'
    assert quote_arg("$HOME") == '"$$HOME"'
    assert shlex.split(quote_arg('a "b"')) == ['a "b"']


def test_hooked_options_are_passed_when_the_companion_has_them_and_refused_when_it_matters():
    cfg = DeployConfig("/dev/ttyUSB0", dry_run=True, cruise_throttle_pct=40.0, sensor_stale_s=0.8,
                       log_folder="/var/log/uanoa", vehicle_sysid=2)
    argv = companion_argv(cfg, ALL_HOOKS)
    joined = " ".join(argv)
    assert "--dry-run" in argv and "--cruise-throttle 40" in joined and "--sensor-stale 0.8" in joined
    assert "--position-stale 0.5" in joined and "--log-dir /var/log/uanoa" in joined and "--target-system 2" in joined
    with pytest.raises(ValueError, match="--dry-run"):  # shadow mode must never be dropped silently
        companion_argv(cfg, set())
    quiet = DeployConfig("/dev/ttyUSB0", log_folder="/var/log/uanoa", vehicle_sysid=2)
    assert companion_argv(quiet, set()) == ["--connect", "/dev/ttyUSB0", "--baud", "921600", "--sysid", "255",
                                            "--policy", "uanoa"]


# -------------------------------------------------------------------------------------------- install
def _unit_lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line and not line.startswith("#")]


def _exec_argv(unit: Path) -> list[str]:
    line = next(line for line in _unit_lines(unit) if line.startswith("ExecStart="))
    return shlex.split(line[len("ExecStart="):].replace("%%", "%"))


def test_install_writes_unit_and_config_idempotently_and_refuses_to_overwrite(tmp_path, checkpoint, capsys):
    from companion.cli import build_parser

    cfg_file = _write(tmp_path / "companion.toml",
                      f'[link]\nconnection = "/dev/ttyACM0"\nbaud = 921600\n[companion]\nsysid = 42\n'
                      f'[policy]\nname = "uanoa"\ncheckpoint = "{checkpoint}"\n[service]\nrestart_sec = 3\n')
    root = tmp_path / "root"
    assert main(["install", "--config", str(cfg_file), "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert "systemctl enable --now uanoa-companion.service" in out and "systemd-sysusers" in out
    unit, config, users = (root / p.lstrip("/") for p in (UNIT_PATH, CONFIG_PATH, SYSUSERS_PATH))
    lines = _unit_lines(unit)
    for expected in ("User=uanoa", "Group=uanoa", "SupplementaryGroups=dialout", "Restart=on-failure", "RestartSec=3",
                     "BindsTo=dev-ttyACM0.device", "After=dev-ttyACM0.device", "KillSignal=SIGTERM",
                     "CacheDirectory=uanoa", "Environment=NUMBA_CACHE_DIR=/var/cache/uanoa/numba", "Nice=-10"):
        assert expected in lines, expected
    assert any(line.startswith("WantedBy=") and "dev-ttyACM0.device" in line for line in lines)
    argv = _exec_argv(unit)
    assert Path(argv[0]).name == "uanoa-companion" and Path(argv[0]).is_absolute()
    args = build_parser().parse_args(argv[1:])  # the companion accepts exactly this command line
    assert (args.connect, args.baud, args.sysid, args.policy, args.checkpoint) == \
        ("/dev/ttyACM0", 921600, 42, "uanoa", str(checkpoint))
    installed = load_config(config)
    assert installed.connection == "/dev/ttyACM0" and installed.companion_sysid == 42 and installed.exec_path == argv[0]
    assert "u uanoa" in users.read_text() and "m uanoa dialout" in users.read_text()
    # idempotent: same bytes, nothing rewritten
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in (unit, config, users)}
    assert {p.status for p in install(cfg_file, root)} == {"unchanged"}
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in before} == before
    # a hand-edited unit is not overwritten without --force
    unit.write_text(unit.read_text().replace("RestartSec=3", "RestartSec=30"))
    assert main(["install", "--config", str(cfg_file), "--root", str(root)]) == 1
    err = capsys.readouterr().err
    assert str(unit) in err and "--force" in err and "RestartSec=30" in unit.read_text()
    assert main(["install", "--config", str(cfg_file), "--root", str(root), "--force"]) == 0
    assert "RestartSec=3" in _unit_lines(unit)
    # the installed config reinstalls to the same files
    assert {p.status for p in install(config, root)} == {"unchanged"}


def test_what_the_unit_names_must_be_reachable_by_the_service_user(tmp_path):
    """systemd runs the companion as the service user: an executable it cannot run fails the unit for ever
    (exit 203), an unreadable checkpoint or key makes it exit 2. Mode bits decide, for that user."""
    import tempfile

    from companion.deploy.install import unreachable

    shared = Path(tempfile.mkdtemp(dir="/tmp"))  # under /tmp, outside pytest's root-only folder
    try:
        shared.chmod(0o755)
        ckpt = shared / "policy.pt"
        ckpt.write_bytes(b"x")
        ckpt.chmod(0o644)
        assert unreachable(str(ckpt), "nobody") is None
        assert "cannot run" in unreachable(str(ckpt), "nobody", execute=True)
        ckpt.chmod(0o600)
        assert "cannot read" in unreachable(str(ckpt), "nobody")
        ckpt.chmod(0o644)
        shared.chmod(0o700)  # a home folder of 0700, as Raspberry Pi OS and Ubuntu make them
        assert f"cannot enter {shared}" in unreachable(str(ckpt), "nobody")
        assert unreachable(str(ckpt), "a-user-sysusers-has-not-made-yet") is not None
        link = shared / "link.pt"
        link.symlink_to(ckpt)
        shared.chmod(0o755)
        assert unreachable(str(link), "nobody") is None  # judged at the file the link resolves to
    finally:
        shutil.rmtree(shared)
    # a real install (root /) refuses such a path before it writes anything; pytest's tmp_path is root's only
    private = _write(tmp_path / "u.pt", "x")
    cfg = parse_config({"link": {"connection": "/dev/ttyACM0"}, "policy": {"checkpoint": str(private)},
                        "service": {"exec": "/bin/sh"}})  # an executable every user can run
    with pytest.raises(InstallError, match=r"\[policy\] checkpoint: uanoa cannot enter"):
        plan(cfg, Path("/"), check_policy=False)


def test_install_into_a_root_folder_warns_about_paths_found_only_on_this_machine(tmp_path, checkpoint, caplog):
    cfg_file = _write(tmp_path / "c.toml", f'[link]\nconnection = "/dev/ttyACM0"\n[policy]\ncheckpoint = "{checkpoint}"\n')
    with caplog.at_level("WARNING", logger="companion.deploy.install"):
        install(cfg_file, tmp_path / "image")
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert f"{checkpoint} exists on this machine but not under" in warned
    caplog.clear()
    inside = tmp_path / "image2" / str(checkpoint).lstrip("/")
    inside.parent.mkdir(parents=True)
    shutil.copy(checkpoint, inside)
    with caplog.at_level("WARNING", logger="companion.deploy.install"):
        install(cfg_file, tmp_path / "image2")
    assert str(checkpoint) not in " ".join(r.getMessage() for r in caplog.records)


def test_install_for_a_network_link_and_its_refusals(tmp_path, checkpoint):
    root = tmp_path / "root"
    cfg_file = _write(tmp_path / "c.toml", '[link]\nconnection = "udpin:0.0.0.0:14550"\n[policy]\nname = "gap"\n'
                                           '[log]\nfolder = "/srv/uanoa"\n')
    install(cfg_file, root)
    lines = _unit_lines(root / UNIT_PATH.lstrip("/"))
    assert "After=network-online.target" in lines and not any(line.startswith("BindsTo=") for line in lines)
    assert "--baud" not in _exec_argv(root / UNIT_PATH.lstrip("/"))
    with pytest.raises(InstallError, match="real /etc"):
        install(cfg_file, "/")
    escape = tmp_path / "escape"
    (escape / "etc").mkdir(parents=True)
    (escape / "etc" / "uanoa").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(InstallError, match="outside --root"):
        install(cfg_file, escape)
    missing = _write(tmp_path / "m.toml", '[link]\nconnection = "/dev/ttyUSB0"\n[policy]\ncheckpoint = "/nope/u.pt"\n')
    with pytest.raises(InstallError, match=r"\[policy\] checkpoint: /nope/u.pt does not exist"):
        install(missing, tmp_path / "r2")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00" * 64)
    broken = _write(tmp_path / "b.toml", f'[link]\nconnection = "/dev/ttyUSB0"\n[policy]\ncheckpoint = "{corrupt}"\n')
    with pytest.raises(InstallError, match="corrupted"):  # a service that could only exit 2 is not installed
        install(broken, tmp_path / "r2")
    shadow = _write(tmp_path / "s.toml", '[link]\nconnection = "/dev/ttyUSB0"\n[companion]\ndry_run = true\n'
                                         '[policy]\nname = "apf"\n')
    with pytest.raises(InstallError, match="--dry-run"):
        install(shadow, tmp_path / "r3", options=set())
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r3").exists()  # nothing written on refusal
    install(shadow, tmp_path / "r4", options=ALL_HOOKS)
    assert "--dry-run" in _exec_argv(tmp_path / "r4" / UNIT_PATH.lstrip("/"))


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_accepts_the_unit(tmp_path, checkpoint):
    cfg_file = _write(tmp_path / "c.toml", '[link]\nconnection = "/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange-if00"\n'
                                           f'[policy]\ncheckpoint = "{checkpoint}"\n[log]\nfolder = "/var/log/uanoa"\n')
    install(cfg_file, tmp_path)
    res = subprocess.run(["systemd-analyze", "verify", str(tmp_path / UNIT_PATH.lstrip("/"))], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr


# --------------------------------------------------------------------------------------------- export
@pytest.mark.filterwarnings("ignore:`torch.jit:DeprecationWarning")
@pytest.mark.parametrize("algo,prev_action,dueling,quantiles", [
    ("uanoa", False, False, 0), ("uanoa", True, False, 0), ("uanoa", True, True, 0), ("uanoa", True, False, 8),
    ("dqn", False, False, 0)])
def test_torchscript_export_acts_like_the_checkpoint(tmp_path, algo, prev_action, dueling, quantiles):
    torch.manual_seed(0)
    net_cfg = NetConfig.for_sensors(SensorConfig(laser_range_m=25.0, laser_beam_width_deg=15.0),
                                    prev_action=prev_action, dueling=dueling, quantiles=quantiles)
    net = build_net(algo, net_cfg)
    with torch.no_grad():  # untrained, but with weights large enough that the greedy action varies
        for p in net.parameters():
            p.normal_(0.0, 0.3 if prev_action else 0.15)
    ckpt = QPolicy(algo, net, net_cfg).save(tmp_path / f"{algo}.pt")
    out = tmp_path / f"{algo}.ts"
    assert main(["export", "--checkpoint", str(ckpt), "--format", "torchscript", "--out", str(out)]) == 0
    assert is_torchscript(out) and not is_torchscript(ckpt)
    ref, ts = QPolicy.load(ckpt), TorchScriptPolicy.load(out)
    assert ts.name == algo and isinstance(load_any_policy(algo, out), TorchScriptPolicy)
    assert ts.trained_laser == ref.trained_laser and ts.trained_laser["laser_range_m"] == 25.0  # survives export
    raw = torch.jit.load(str(out))  # the file alone: (obs (B,16), h (1,B,H)) -> (q (B,13), h)
    q, h = raw(torch.zeros(2, 16), torch.zeros(1, 2, ts.hidden))
    assert q.shape == (2, 13) and h.shape == (1, 2, ts.hidden)
    rng = np.random.default_rng(0)
    s_ref, s_ts = ref.initial_state(3), ts.initial_state(3)
    assert s_ref.shape == s_ts.shape
    actions = []
    for step in range(300):
        obs = rng.random((3, 16), dtype=np.float32)
        obs[:, 14:] = obs[:, 14:] * 2 - 1  # sin, cos of the goal bearing
        if step == 150:  # a new goal for boat 1
            s_ref, s_ts = ref.reset_state(s_ref, [False, True, False]), ts.reset_state(s_ts, [False, True, False])
        q_ref, _ = ref.q_values(obs, s_ref)
        q_ts, _ = ts.q_values(obs, s_ts)
        a_ref, s_ref = ref.act(obs, s_ref)
        a_ts, s_ts = ts.act(obs, s_ts)
        np.testing.assert_array_equal(a_ref, a_ts)
        np.testing.assert_allclose(q_ts, q_ref, atol=1e-5)
        np.testing.assert_allclose(s_ts, s_ref, atol=1e-5)
        actions += list(a_ref)
    assert len(set(actions)) > 1  # the comparison saw different decisions, not one constant action
    if algo == "uanoa":
        assert np.abs(s_ref).max() > 0.01  # the hidden state was really carried


def test_export_errors_are_clear(tmp_path, capsys, checkpoint):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint" * 8)
    assert main(["export", "--checkpoint", str(bad)]) == 2  # a bad option, as --help says
    assert "corrupted" in capsys.readouterr().err
    with pytest.raises(CheckpointError, match="not a loadable TorchScript"):
        TorchScriptPolicy.load(checkpoint)
    if not onnx_available():
        assert main(["export", "--checkpoint", str(checkpoint), "--format", "onnx"]) == 1
        err = capsys.readouterr().err
        assert "onnx" in err and "not installed" in err and "--format torchscript" in err


# ------------------------------------------------------------------------------------ preflight units
def _probe(**params) -> pf.Probe:
    base = {"FRAME_CLASS": 2, "SYSID_MYGCS": 255, "RC_OVERRIDE_TIME": 3, "RC1_MIN": 1000, "RC1_TRIM": 1500,
            "RC1_MAX": 2000, "RC3_MIN": 1000, "RC3_TRIM": 1500, "RC3_MAX": 2000, "MODE_CH": 8,
            "MODE1": 0, "MODE2": 0, "MODE3": 0, "MODE4": 0, "MODE5": 0, "MODE6": 4}
    base.update(params)
    return pf.Probe(params={k: float(v) for k, v in base.items() if v is not None})


OPTS = pf.PreflightOptions("tcp:127.0.0.1:5760")


@pytest.mark.parametrize("params, check, ok, words", [
    ({}, "mode", True, "6 HOLD"),
    ({"MODE6": 0}, "mode", False, "no position selects HOLD"),
    ({f"MODE{i}": 4 for i in range(1, 6)}, "mode", False, "no position selects MANUAL"),
    ({"MODE_CH": 0}, "mode", False, "MODE_CH=0"),
    ({"MODE_CH": 3}, "mode", False, "overrides that channel"),
    ({"MODE3": None}, "mode", False, "MODE3 not reported"),
    ({"RC_OVERRIDE_TIME": 0}, "override", False, "disabled"),
    ({"RC_OVERRIDE_TIME": -1}, "override", False, "never lapse"),
    ({"RC_OVERRIDE_TIME": 0.2}, "override", False, "below"),
    ({"RC_OVERRIDE_TIME": 60}, "override", False, "above"),
    ({"RC1_MIN": 1600}, "rc1", False, "MIN < TRIM < MAX"),
    ({"RC1_MAX": 2100}, "rc1", False, "<= 2000"),
    ({"RC1_TRIM": None}, "rc1", False, "RC1_TRIM not reported"),
    ({"RCMAP_ROLL": 2}, "rc1", False, "RCMAP_ROLL=2"),
    ({"RC3_MIN": 1100, "RC3_TRIM": 1500, "RC3_MAX": 1900}, "rc3", True, "1100/1500/1900"),
    ({"FRAME_CLASS": 1}, "frame", False, "FRAME_CLASS=2"),
    ({"SYSID_MYGCS": 1}, "sysid", False, "SYSID_MYGCS=255"),
])
def test_parameter_checks(params, check, ok, words):
    probe = _probe(**params)
    fn = {"mode": pf.check_mode_switch, "override": pf.check_override_time, "frame": pf.check_frame_class,
          "sysid": pf.check_sysid, "rc1": lambda p, o: pf.check_rc_channel(p, o, 1, "steering", "RCMAP_ROLL"),
          "rc3": lambda p, o: pf.check_rc_channel(p, o, 3, "throttle", "RCMAP_THROTTLE")}[check]
    res = fn(probe, OPTS)
    assert res.ok is ok, res
    assert words in res.detail + " " + res.fix
    if not ok:
        assert res.fix


def test_rangefinder_rate_estimate():
    assert pf.measured_rate_hz([i * 0.1 for i in range(15)], 1.5) == pytest.approx(10.0)
    assert pf.measured_rate_hz([i * 0.1 for i in range(5)], 1.5) == pytest.approx(5 / 1.5)  # stopped early


def _fan_frame(distances_cm, max_cm=3000):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=158)
    d = list(distances_cm) + [65535] * (72 - len(distances_cm))
    msg = tx.obstacle_distance_encode(0, 0, d, 15, 20, max_cm, 15.0, -90.0, 12)
    return mavlink2.MAVLink(None).decode(bytearray(msg.pack(tx)))


@pytest.mark.parametrize("distances_cm, max_cm, ok, expect", [
    ([3001] * 13, 3000, True, "13/13 rays covered"),
    ([65535] * 2 + [3001] * 9 + [65535] * 2, 3000, False, "9/13 rays covered"),  # a 120° sensor
    ([1201] * 13, 1200, False, "--max-range"),  # a 12 m sensor: its "nothing seen" is not clear to 30 m
])
def test_preflight_reads_the_fan_as_the_companion_does(distances_cm, max_cm, ok, expect):
    frames = [_fan_frame(distances_cm, max_cm) for _ in range(16)]
    probe = pf.Probe(obstacle_times=[0.1 * i for i in range(16)], obstacle_last=frames[-1])
    res = pf.check_rangefinder(probe, pf.PreflightOptions("tcp:127.0.0.1:9"))
    assert res.ok == ok and expect in res.detail + (res.fix or ""), res


def test_preflight_takes_the_fan_the_companion_will_read_with_max_range():
    opts = pf.PreflightOptions("tcp:127.0.0.1:9", policy="gap", max_range_m=12.0)
    fan = pf.preflight_fan(opts)
    assert fan.max_range_m == 12.0 and fan.n_rays == 13
    frames = [_fan_frame([1201] * 13, 1200) for _ in range(16)]
    probe = pf.Probe(obstacle_times=[0.1 * i for i in range(16)], obstacle_last=frames[-1])
    assert pf.check_rangefinder(probe, opts, fan).ok  # a 12 m sensor, accepted as the companion would
    assert not pf.check_rangefinder(probe, opts).ok  # against the trained 30 m fan it is refused


def test_preflight_without_a_vehicle_fails_fast(tmp_path):
    from sitl_helpers import free_port

    results = pf.run_preflight(pf.PreflightOptions(f"tcp:127.0.0.1:{free_port()}", timeout_s=2, policy="gap"))
    assert not results[0].ok and "cannot open" in results[0].detail and results[0].fix
    assert all(not r.ok and "not checked" in r.detail for r in results[1:-1])
    assert results[-1].ok  # the gap follower needs no checkpoint


@pytest.mark.parametrize("argv, error", [(["--timeout", "nan"], "--timeout: must be a finite number above 0"),
                                         (["--timeout", "0"], "--timeout: must be a finite number above 0"),
                                         (["--baud", "115"], "shorthand for 115200")])
def test_preflight_refuses_bad_options_before_listening(argv, error, capsys):
    with pytest.raises(SystemExit) as exit_:  # a NaN timeout would never end
        main(["preflight", "--connect", "tcp:127.0.0.1:9", "--policy", "gap", *argv])
    assert exit_.value.code == 2 and error in capsys.readouterr().err


def test_preflight_refuses_a_connection_string_the_companion_would_refuse(capsys):
    # a MAVSDK URL: the fix is the same string in pymavlink's form, not a wait on a link that cannot open
    assert main(["preflight", "--connect", "udpin://0.0.0.0:14540", "--policy", "gap"]) == 2
    assert '--connect: that is a MAVSDK URL; the companion uses pymavlink strings: "udpin:0.0.0.0:14540"' in \
        capsys.readouterr().err


# ------------------------------------------------------------------------------ preflight on the sim
@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("deploy_sim")
    params = tmp / "sim.parm"
    # MODE1 MANUAL, MODE6 HOLD: applied if the simulator has ArduPilot Rover's MODE1..MODE6 (else ignored)
    params.write_text("MODE1,0\nMODE6,4\n")
    factory = SitlFactory(tmp)
    proc = factory("--params", str(params))
    yield proc
    factory.stop_all()


def _sim_has_mode_params() -> bool:
    from sim.mavlink.params import ParamStore

    return all(name in ParamStore() for name in pf.MODE_PARAMS)


def _by_name(results) -> dict[str, pf.CheckResult]:
    return {r.name: r for r in results}


def test_preflight_passes_on_the_simulator(sim, checkpoint, capsys):
    code = main(["preflight", "--connect", f"tcp:127.0.0.1:{sim.port}", "--checkpoint", str(checkpoint),
                 "--timeout", "10"])
    out = capsys.readouterr().out
    for name in ("link/heartbeat", "GNSS fix", "rangefinder rate", "FRAME_CLASS", "SYSID_MYGCS", "RC_OVERRIDE_TIME",
                 "RC_OPTIONS", "RC1 (steering)", "RC3 (throttle)", "policy/checkpoint"):
        assert f"PASS  {name}" in out, out
    assert "surface boat" in out and "13/13 rays" in out
    assert "FS_GCS_ENABLE 0" in out  # the simulator's default, shown beside the override timeout
    if _sim_has_mode_params():
        assert "PASS  mode switch" in out and code == 0, out
    else:  # the simulator lacks MODE1..MODE6: the check must say so, and preflight must fail
        assert "FAIL  mode switch" in out and "MODE1" in out and code == 1, out


def test_preflight_names_a_sysid_mismatch_and_a_corrupted_checkpoint(sim, tmp_path):
    gcs = sim.gcs()
    try:
        assert set_param(gcs, "SYSID_MYGCS", 42).param_value == 42
        assert set_param(gcs, "RC_OPTIONS", 3, 6).param_value == 3
        bad = tmp_path / "bad.pt"
        bad.write_bytes(b"\x00garbage" * 16)
        results = _by_name(pf.run_preflight(pf.PreflightOptions(f"tcp:127.0.0.1:{sim.port}", checkpoint=str(bad),
                                                                timeout_s=10)))
    finally:
        set_param(gcs, "SYSID_MYGCS", 255)
        set_param(gcs, "RC_OPTIONS", 0, 6)
        gcs.close()
    options = results["RC_OPTIONS"]
    assert not options.ok and "bit 1" in options.detail and "RC_OPTIONS=1" in options.fix
    sysid = results["SYSID_MYGCS"]
    assert not sysid.ok and "42" in sysid.detail and "sends as sysid 255" in sysid.detail
    assert "SYSID_MYGCS=255" in sysid.fix and "sysid = 42" in sysid.fix
    policy = results["policy/checkpoint"]
    assert not policy.ok and str(bad) in policy.detail and "corrupted" in policy.detail
    assert results["link/heartbeat"].ok and results["rangefinder rate"].ok and results["RC1 (steering)"].ok


def test_export_writes_beside_a_run_checkpoint_but_not_into_the_package(tmp_path):
    assert default_out(tmp_path / "run" / "final.pt", "torchscript") == tmp_path / "run" / "final.ts"
    assert default_out(tmp_path / "run" / "final.pt", "onnx") == tmp_path / "run" / "final.onnx"
    assert default_out(PRETRAINED_DIR / "dqn.pt", "torchscript") == Path("dqn.ts")  # the current folder


def test_a_log_folder_outside_var_log_must_be_the_service_users(tmp_path, checkpoint, caplog):
    root = tmp_path / "root"
    text = (f'[link]\nconnection = "tcp:127.0.0.1:5760"\n[policy]\nname = "uanoa"\ncheckpoint = "{checkpoint}"\n'
            '[log]\nfolder = "/srv/uanoa-log"\n[service]\nuser = "nobody"\n')
    cfg_file = _write(tmp_path / "companion.toml", text)
    assert main(["install", "--config", str(cfg_file), "--root", str(root)]) == 0  # missing: a warning naming the fix
    assert "does not exist and systemd does not create it" in caplog.text and "install -d -o nobody" in caplog.text
    # on a real install the mode bits decide (a folder of this machine, outside pytest's 0700 tmp folder)
    outer = Path(tempfile.mkdtemp(prefix="uanoa-srv-", dir="/tmp"))
    try:
        folder = outer / "uanoa-log"
        folder.mkdir()
        for outer_mode, mode, ok in ((0o755, 0o755, False), (0o755, 0o722, False), (0o700, 0o777, False),
                                     (0o755, 0o777, True)):
            outer.chmod(outer_mode)
            folder.chmod(mode)
            assert (unwritable(str(folder), "nobody") is None) == ok, (oct(outer_mode), oct(mode))
        assert unwritable(str(folder), "no-such-user-yet") is None  # sysusers has not made it: nothing to judge
    finally:
        outer.chmod(0o755)
        shutil.rmtree(outer)
