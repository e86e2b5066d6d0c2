"""MAVLink 2 message signing between the companion and the vehicle.

Key files (raw 32 bytes or MAVProxy's SHA-256 of a passphrase); the signature check (replays, wrong
keys, old recordings and a forged far-future timestamp are refused, the genuine sender is not shut
out); the companion's link signs and, with --require-signing, drops unsigned input; the deploy config
and uanoa-sitl pass the key on. With real processes: a keyed simulator refuses an unsigned client's arm
command and RC override (and says so in its log) while a signed companion arms it and steers; a
companion that requires signatures ignores an unsigned vehicle altogether.
"""

from __future__ import annotations

import hashlib
import socket
import subprocess
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion import sitl
from companion.deploy.config import ConfigError, DeployConfig, load_config
from companion.deploy.systemd import companion_argv
from companion.link import MavlinkLink
from companion.protocol import MessageBuilder
from sim.mavlink.links import Link
from sim.mavlink.rc import throttle_pct_to_pwm
from sim.mavlink.signing import NEW_STREAM_WINDOW, Signing, SigningKeyError, is_signed, load_key, now_timestamp
from sitl_helpers import recv, start_companion, wait_gps

PASSPHRASE = "uanoa boat key"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()
SPEEDUP = 5.0
CRUISE_PWM = throttle_pct_to_pwm(27.67)


@pytest.fixture
def key_file(tmp_path) -> Path:
    path = tmp_path / "signing.key"
    path.write_text(PASSPHRASE + "\n")
    path.chmod(0o600)
    return path


def _sender(key: bytes | None, sysid: int = 255, compid: int = 190, link_id: int = 3):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        Signing(key).attach(mav, link_id, None)
    return mav


def _override_frame(mav) -> bytes:
    return mav.rc_channels_override_encode(1, 1, 1900, *([65535] * 7)).pack(mav)


# ------------------------------------------------------------------------------------------ key files
def test_key_file_is_32_raw_bytes_or_a_passphrase_hashed_like_mavproxy(tmp_path, key_file):
    assert load_key(key_file) == KEY  # MAVProxy: `signing setup uanoa boat key` -> sha256 of the passphrase
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(1, 33)))
    assert load_key(raw) == bytes(range(1, 33))
    for content, words in ((b"", "empty"), (b"\n", "empty"), (bytes(32), "all-zero"), (b"a\nb\n", "several lines"),
                           (b"\xff\xfe" * 7, "32 raw bytes or a passphrase")):
        bad = tmp_path / "bad.key"
        bad.write_bytes(content)
        with pytest.raises(SigningKeyError, match=words):
            load_key(bad)
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_key(tmp_path / "missing.key")


# ------------------------------------------------------------------------------------- the check itself
def test_signature_check_refuses_unsigned_wrong_key_replay_and_old_recordings_and_cannot_be_poisoned():
    vehicle = Link("test", 1, 1, Signing(KEY))
    good = _sender(KEY)
    frame = _override_frame(good)
    assert is_signed(frame)
    (msg,) = vehicle.feed(frame)
    assert msg.get_signed()
    (msg,) = vehicle.feed(frame)  # the same frame again: a replay
    assert not msg.get_signed()
    (msg,) = vehicle.feed(_override_frame(_sender(None)))
    assert not msg.get_signed()
    (msg,) = vehicle.feed(_override_frame(_sender(b"x" * 32)))  # another key
    assert not msg.get_signed()
    old = _sender(KEY, compid=191)
    old.signing.timestamp = now_timestamp() - 2 * NEW_STREAM_WINDOW  # a two-minute-old recording
    (msg,) = vehicle.feed(_override_frame(old))
    assert not msg.get_signed()
    # a forger without the key sends a frame "from" the genuine stream with a timestamp far ahead ...
    forger = _sender(b"y" * 32, link_id=3)
    forger.signing.timestamp = now_timestamp() + 10**12
    (msg,) = vehicle.feed(_override_frame(forger))
    assert not msg.get_signed()
    # ... and the genuine sender is still believed (pymavlink's own check would now refuse it as "old")
    (msg,) = vehicle.feed(_override_frame(good))
    assert msg.get_signed()


def test_a_sender_whose_clock_is_behind_takes_up_the_time_it_hears():
    """A companion computer without a real-time clock can boot minutes behind the autopilot, which refuses a
    new stream more than a minute older than its own time: once it has heard the vehicle's signed frames,
    its own timestamps start from theirs."""
    companion = Signing(KEY)
    vehicle = _sender(KEY)
    vehicle.signing.timestamp = now_timestamp() + 10 * NEW_STREAM_WINDOW  # the vehicle's time, 10 minutes on
    receiver = Link("companion", 255, 191, companion)
    (msg,) = receiver.feed(_override_frame(vehicle))
    assert msg.get_signed()
    out = mavlink2.MAVLink(None, srcSystem=255, srcComponent=191)
    companion.attach(out, 0, None)
    companion.keep_up(out)
    assert out.signing.timestamp >= vehicle.signing.timestamp - 1  # the timestamp of the frame it heard
    checker = Signing(KEY)
    checker.timestamp = vehicle.signing.timestamp  # the autopilot's own idea of the time
    (msg,) = Link("vehicle", 1, 1, checker).feed(_override_frame(out))
    assert msg.get_signed()  # accepted: without keep_up it would be 10 minutes old


def _server() -> tuple[socket.socket, int]:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    srv.settimeout(5.0)
    return srv, srv.getsockname()[1]


def _heartbeat(mav) -> bytes:
    return mav.heartbeat_encode(11, 3, 1, 0, 4).pack(mav)


def _first(link: MavlinkLink, wall_s: float = 1.0):
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        msg = link.recv(0.05)
        if msg is not None:
            return msg
    return None


@pytest.mark.parametrize("require", [True, False])
def test_companion_link_signs_everything_and_drops_unsigned_input_when_required(require, caplog):
    srv, port = _server()
    link = MavlinkLink(f"tcp:127.0.0.1:{port}", 255, 191, silence_timeout_s=0, signing_key=KEY,
                       require_signing=require)
    try:
        peer, _ = srv.accept()
        peer.settimeout(5.0)
        link.send(MessageBuilder().heartbeat(False))
        frame = peer.recv(1024)
        vehicle_side = Link("vehicle", 1, 1, Signing(KEY))
        (msg,) = vehicle_side.feed(frame)
        assert is_signed(frame) and msg.get_signed() and msg.get_srcComponent() == 191
        with caplog.at_level("WARNING"):
            peer.sendall(_heartbeat(_sender(None, 1, 1)))  # an unsigned vehicle
            got = _first(link)
        if require:
            assert got is None and link.refused == {0: 1}
            assert any("ignored unsigned" in r.getMessage() and "HEARTBEAT" in r.getMessage()
                       for r in caplog.records)
        else:
            assert got is not None and got.get_type() == "HEARTBEAT" and link.unsigned_accepted == 1
        peer.sendall(_heartbeat(_sender(KEY, 1, 1, link_id=7)))  # a signed vehicle is always heard
        got = _first(link)
        assert got is not None and got.get_signed()
        peer.close()
    finally:
        link.close()
        srv.close()


# ----------------------------------------------------------------------------- deploy and uanoa-sitl
def test_deploy_config_and_uanoa_sitl_pass_the_key_on(tmp_path, key_file, monkeypatch):
    conf = tmp_path / "c.toml"
    conf.write_text('[link]\nconnection = "/dev/ttyUSB0"\nsigning_key = "signing.key"\nrequire_signing = true\n')
    cfg = load_config(conf)
    assert cfg.signing_key == str(key_file) and cfg.require_signing
    argv = companion_argv(cfg)
    i = argv.index("--signing-key")
    assert argv[i + 1] == str(key_file) and "--require-signing" in argv
    with pytest.raises(ValueError, match="--signing-key"):  # never dropped silently by an older companion
        companion_argv(cfg, {"--connect"})
    conf.write_text('[link]\nconnection = "/dev/ttyUSB0"\nrequire_signing = true\n')
    with pytest.raises(ConfigError, match="signing_key"):
        load_config(conf)
    assert companion_argv(DeployConfig("/dev/ttyUSB0")).count("--signing-key") == 0

    started = []

    class Exited:
        returncode = 1

        def poll(self):
            return 1

    monkeypatch.setattr(sitl, "_start", lambda cmd, log_path: started.append(cmd) or Exited())
    cfg = sitl.SitlConfig("primary", signing_key=str(key_file))
    record = sitl.run_episode(cfg, 0, tmp_path, 10)
    assert record["outcome"] == "error"  # the fake processes exit at once; what matters is their commands
    sim_cmd, comp_cmd = started
    assert sim_cmd[sim_cmd.index("--signing-key") + 1] == str(key_file)
    assert comp_cmd[comp_cmd.index("--signing-key") + 1] == str(key_file) and "--require-signing" in comp_cmd


# ------------------------------------------------------------------------------------ real processes
@pytest.fixture
def companions():
    procs: list[subprocess.Popen] = []
    yield procs
    for p in procs:
        sitl._stop(p)


def _vehicle(m) -> bool:
    return m.get_srcSystem() == 1 and m.get_srcComponent() == 1


def test_keyed_simulator_refuses_unsigned_commands_and_a_signed_companion_steers_it(tmp_path, key_file, factory,
                                                                                     companions):
    sim = factory("--signing-key", str(key_file), speedup=SPEEDUP)
    plain = sim.gcs()  # no key: it still reads the signed telemetry
    assert wait_gps(plain)
    plain.mav.command_long_send(1, 1, 176, 0, 1, 0, 0, 0, 0, 0, 0)  # MANUAL
    plain.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
    for _ in range(5):
        plain.mav.rc_channels_override_send(1, 1, 1900, 65535, 1800, 65535, 65535, 65535, 65535, 65535)
        time.sleep(0.05)
    assert recv(plain, "COMMAND_ACK", 1.5) is None  # dropped, not even refused with an ACK
    rc = recv(plain, "RC_CHANNELS", 3.0)
    assert (rc.chan1_raw, rc.chan3_raw) == (1500, 1500)
    hb = recv(plain, "HEARTBEAT", 3.0, _vehicle)
    assert not hb.base_mode & 128
    log = sim.log()
    assert "refused unsigned COMMAND_LONG from 255/190" in log
    assert "refused unsigned RC_CHANNELS_OVERRIDE from 255/190" in log
    assert log.count("refused unsigned RC_CHANNELS_OVERRIDE") == 1  # one line per kind, not one per frame

    # the same override signed with the key is obeyed (so the check above could have seen one)
    keyed = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sim.port}", source_system=255, source_component=190,
                                       dialect="ardupilotmega", autoreconnect=False)
    keyed.setup_signing(KEY, sign_outgoing=True)
    keyed.mav.rc_channels_override_send(1, 1, 1900, 65535, 65535, 65535, 65535, 65535, 65535, 65535)
    assert recv(plain, "RC_CHANNELS", 3.0, lambda m: m.chan1_raw == 1900) is not None
    keyed.mav.rc_channels_override_send(1, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    assert recv(plain, "RC_CHANNELS", 3.0, lambda m: m.chan1_raw == 1500) is not None
    keyed.close()

    # a companion with the key arms the boat and steers it; nothing it sends is refused
    t0 = time.monotonic()
    companions.append(start_companion(sim.port, tmp_path / "comp", "--signing-key", str(key_file),
                                      "--require-signing"))
    armed = recv(plain, "HEARTBEAT", 40.0, lambda m: _vehicle(m) and m.base_mode & 128 and m.custom_mode == 0)
    assert armed is not None, (tmp_path / "comp" / "companion.log").read_text()[-3000:]
    texts, throttles, rudders = [], set(), set()
    end = time.monotonic() + 15.0
    while time.monotonic() < end and not (len(rudders - {1500}) >= 2 and CRUISE_PWM in throttles
                                          and any(t.startswith("UANOA: engaged") for t in texts)):
        m = recv(plain, ["STATUSTEXT", "RC_CHANNELS"], 1.0)
        if m is not None and m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m is not None:
            throttles.add(m.chan3_raw)
            if m.chan3_raw == CRUISE_PWM:
                rudders.add(m.chan1_raw)
    print(f"\nsigned companion: steering {time.monotonic() - t0:.1f} s after its start; rudder PWMs {sorted(rudders)}")
    assert any(t.startswith("UANOA: engaged") for t in texts), texts
    assert CRUISE_PWM in throttles and len(rudders - {1500}) >= 2  # cruise throttle; the random policy steers
    assert not [line for line in sim.log().splitlines() if "refused" in line and "255/191" in line]
    comp_log = (tmp_path / "comp" / "companion.log").read_text()
    assert "signed, unsigned input ignored" in comp_log and "vehicle sysid 1 compid 1" in comp_log


def test_companion_requiring_signatures_ignores_an_unsigned_vehicle(tmp_path, key_file, factory, companions):
    sim = factory(speedup=SPEEDUP)  # no key: every frame it sends is unsigned
    gcs = sim.gcs()
    gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS the simulator has heard gets the other links' broadcasts
    assert wait_gps(gcs)
    companions.append(start_companion(sim.port, tmp_path / "comp", "--signing-key", str(key_file),
                                      "--require-signing"))
    # the companion is up and connected: its (signed) heartbeat reaches the GCS through the simulator
    assert recv(gcs, "HEARTBEAT", 40.0, lambda m: m.get_srcComponent() == 191) is not None
    end = time.monotonic() + 20.0 / SPEEDUP  # 20 s of vehicle time; an unsigned companion arms within 5
    rc_seen = []
    while time.monotonic() < end:
        m = recv(gcs, ["HEARTBEAT", "RC_CHANNELS"], 1.0)
        if m is None:
            continue
        if m.get_type() == "HEARTBEAT" and _vehicle(m):
            assert not m.base_mode & 128, "the companion armed an unsigned vehicle"
        elif m.get_type() == "RC_CHANNELS":
            rc_seen.append((m.chan1_raw, m.chan3_raw))
    assert rc_seen and set(rc_seen) == {(1500, 1500)}  # never an override
    comp_log = (tmp_path / "comp" / "companion.log").read_text()
    assert "ignored unsigned or wrongly signed HEARTBEAT" in comp_log
    assert "vehicle sysid" not in comp_log  # it never locked onto the unsigned autopilot
    assert "interval set" not in sim.log()  # and asked it for nothing (stream requests need a locked vehicle)


def test_uanoa_sitl_with_a_signing_key_sails_an_episode_signed_end_to_end(tmp_path, key_file):
    from test_companion_e2e import EASY, POLICY

    scenario = tmp_path / "easy.toml"
    scenario.write_text(EASY)
    cfg = sitl.SitlConfig(str(scenario), episodes=1, seed=0, speedup=10.0, policy=POLICY,
                          log_dir=str(tmp_path / "logs"), episode_timeout_s=90.0, signing_key=str(key_file))
    result = sitl.run(cfg)
    sim_log = (tmp_path / "logs" / "sim-0.log").read_text()
    comp_log = (tmp_path / "logs" / "companion-0.log").read_text()
    assert result["episodes"][0]["outcome"] == "success", comp_log[-3000:]
    assert "MAVLink 2 signing on" in sim_log and "refused unsigned" not in sim_log and "bad signature" not in sim_log
    assert "signed, unsigned input ignored" in comp_log and "ignored unsigned" not in comp_log
