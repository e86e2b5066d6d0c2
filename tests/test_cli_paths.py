"""Wrong output paths and ids fail at once, before any work, with the fix (sim.cli_paths, the commands)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from sim.cli_paths import output_file, output_folder


def test_an_output_file_is_no_folder_and_lies_under_folders_only(tmp_path):
    (tmp_path / "a_file").write_text("x")
    assert output_file()(str(tmp_path / "new" / "deeper" / "r.json")) == tmp_path / "new" / "deeper" / "r.json"
    assert output_file()(str(tmp_path / "a_file")) == tmp_path / "a_file"  # an existing file is overwritten
    with pytest.raises(argparse.ArgumentTypeError, match=r"is a folder; name a file in it, e\.g\. .*/out\.json"):
        output_file()(str(tmp_path))
    with pytest.raises(argparse.ArgumentTypeError, match="a_file is a file, so no folder can be made there"):
        output_file()(str(tmp_path / "a_file" / "r.json"))
    with pytest.raises(argparse.ArgumentTypeError, match="give a name ending in .png"):
        output_file(".png")(str(tmp_path / "picture.txt"))
    assert output_file(".png")(str(tmp_path / "picture.PNG")).name == "picture.PNG"
    with pytest.raises(argparse.ArgumentTypeError, match=r"e\.g\. .*/uanoa\.ts"):
        output_file(example="uanoa.ts")(str(tmp_path))


def test_an_output_folder_is_no_file_and_lies_under_folders_only(tmp_path):
    (tmp_path / "a_file").write_text("x")
    assert output_folder(str(tmp_path / "run" / "one")) == tmp_path / "run" / "one"
    assert output_folder(str(tmp_path)) == tmp_path
    with pytest.raises(argparse.ArgumentTypeError, match="is a file; name a folder"):
        output_folder(str(tmp_path / "a_file"))
    with pytest.raises(argparse.ArgumentTypeError, match="is a file, so no folder can be made there"):
        output_folder(str(tmp_path / "a_file" / "run"))


@pytest.mark.parametrize("argv, message", [
    (["--connect", "nonsense"], "--connect: no serial device 'nonsense'; expected one under /dev/"),
    (["--connect", "tcp:127.0.0.1:5760", "--sysid", "300"], "a MAVLink id lies from 1 to 255"),
    (["--connect", "tcp:127.0.0.1:5760", "--compid", "0"], "0 is broadcast"),
    (["--connect", "tcp:127.0.0.1:5760", "--cruise-throttle", "200"], "above 0 and at most 100 percent"),
    (["--connect", "tcp:127.0.0.1:5760", "--cruise-throttle", "0"], "a boat at 0 cannot steer"),
    (["--connect", "tcp:127.0.0.1:5760", "--sensor-stale", "0.01"], "must be at least 0.2 s"),
    (["--connect", "tcp:127.0.0.1:5760", "--position-stale", "nan"], "must be at least 0.2 s"),
])
def test_the_companion_refuses_a_bad_link_id_or_throttle_before_connecting(argv, message, capsys):
    from companion.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_sitl_results_and_demo_refuse_bad_options_before_any_episode(tmp_path, capsys):
    from companion.sitl import main as sitl_main
    from policies.results import main as results_main
    from sim.demo import main as demo_main

    cases = [(sitl_main, ["--scenario", "primary", "--json", str(tmp_path / "s.json"), "--gcs", "tcp:1.2.3.4:5"],
              "over UDP, udp:HOST:PORT"),
             (sitl_main, ["--scenario", "primary", "--json", str(tmp_path)], "is a folder"),
             (results_main, ["--policies", ",", "--out", str(tmp_path / "r.md")], "--policies names no policy"),
             (demo_main, ["--png", str(tmp_path / "demo.jpg")], "give a name ending in .png"),
             (demo_main, ["--seed", "-1", "--png", str(tmp_path / "demo.png")], "--seed must be 0 or more")]
    for main, argv, message in cases:
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2 and message in capsys.readouterr().err, argv
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_an_atomic_write_keeps_the_mode_follows_links_and_writes_devices_straight(tmp_path):
    import os
    import stat

    from sim.atomic_file import write_text_atomic

    fresh = write_text_atomic(tmp_path / "new.json", "{}")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o666 & ~mask  # as open() would make it, not mkstemp's 0600
    kept = tmp_path / "kept.json"
    kept.write_text("old")
    kept.chmod(0o640)
    write_text_atomic(kept, "new")
    assert kept.read_text() == "new" and stat.S_IMODE(kept.stat().st_mode) == 0o640
    link = tmp_path / "link.json"
    link.symlink_to(kept)
    write_text_atomic(link, "through the link")
    assert link.is_symlink() and kept.read_text() == "through the link"
    assert write_text_atomic("/dev/null", "gone") == Path("/dev/null")  # no rename over a device
    assert Path("/dev/null").is_char_device()
    assert output_file()("/dev/null") == Path("/dev/null")
