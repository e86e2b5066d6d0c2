"""A learned policy records the laser fan it was trained on, and every command that runs it on another
fan says so: the same weights on ideal rays and on 15° beams are different policies (docs/EXPERIMENTS.md)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from companion.perception import FanConfig
from companion.policy_runtime import policy_fan
from policies.agents import NetConfig, QPolicy, build_net, pretrained_path
from policies.base import laser_mismatch
from policies.checkpoint import CheckpointError
from policies.classical import GapFollowerPolicy
from policies.ensemble import load_q_policy
from policies.evaluate import main as eval_main
from policies.train import TrainConfig, Trainer
from sim.scenario import SCENARIO_DIR, load_scenario
from sim.sensors import SensorConfig

BEAMS = SensorConfig(laser_beam_width_deg=15.0)


def _policy(sensors: SensorConfig | None) -> QPolicy:
    cfg = NetConfig.for_sensors(sensors) if sensors is not None else NetConfig()
    return QPolicy("uanoa", build_net("uanoa", cfg), cfg)


def _scenario_copy(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = (SCENARIO_DIR / f"{name}.toml").read_text()
    assert old in text
    path = tmp_path / f"{name}_variant.toml"
    path.write_text(text.replace(old, new))
    return path


def test_a_training_run_records_its_scenarios_laser(tmp_path):
    scenario = _scenario_copy(tmp_path, "train", "[sensors]\n", "[sensors]\nlaser_range_m = 25.0\n")
    trainer = Trainer(TrainConfig(scenario=str(scenario), env_steps=64, lanes=4, replay_steps=50), tmp_path / "run")
    policy = QPolicy.load(trainer.save("last.pt"))
    assert policy.trained_laser == {"laser_rays": 13, "laser_span_deg": 180.0, "laser_range_m": 25.0,
                                    "laser_beam_width_deg": 15.0}


def test_laser_mismatch_names_each_differing_key():
    assert laser_mismatch(_policy(BEAMS), BEAMS) is None
    warning = laser_mismatch(_policy(BEAMS), SensorConfig(laser_range_m=40.0))
    assert "laser_beam_width_deg 15 (scenario 0)" in warning and "laser_range_m 30 (scenario 40)" in warning
    assert "laser_rays" not in warning
    assert "does not record" in laser_mismatch(_policy(None), BEAMS)  # a checkpoint from before the record
    assert laser_mismatch(GapFollowerPolicy(), BEAMS) is None  # classical policies read any fan


def test_shipped_checkpoints_were_trained_on_the_laser_of_every_shipped_scenario():
    """Fails when a scenario's laser changes without retraining: RESULTS.md would then measure a policy
    on a sensor it never saw."""
    for algo in ("uanoa", "dqn"):
        trained = load_q_policy(pretrained_path(algo)).trained_laser
        for name in ("train", "primary", "medium", "advanced"):
            assert trained == load_scenario(name).sensors.laser_geometry(), (algo, name)


def test_uanoa_eval_warns_when_the_scenario_has_another_laser(tmp_path, capsys):
    rays = _scenario_copy(tmp_path, "primary", "laser_beam_width_deg = 15.0", "laser_beam_width_deg = 0.0")
    assert eval_main(["--scenario", str(rays), "--episodes", "1"]) == 0
    err = capsys.readouterr().err
    assert "uanoa-eval: warning: the policy was trained on another laser: laser_beam_width_deg 15 (scenario 0)" in err
    assert eval_main(["--scenario", "primary", "--episodes", "1"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_the_companion_reads_the_fan_the_policy_was_trained_on(caplog):
    with caplog.at_level(logging.WARNING, logger="companion"):
        fan = policy_fan(_policy(SensorConfig(laser_range_m=25.0, laser_beam_width_deg=15.0)), None)
        assert fan == FanConfig(max_range_m=25.0) and not caplog.records
        assert policy_fan(_policy(BEAMS), 40.0).max_range_m == 40.0
        assert "differs from the 30 m the policy was trained with" in caplog.text
        caplog.clear()
        policy_fan(_policy(SensorConfig()), None)  # ideal rays: the companion bins 15° sectors
        assert "trained on 0° beams" in caplog.text
        caplog.clear()
        assert policy_fan(_policy(None)) == FanConfig() and "does not record the laser" in caplog.text
    assert policy_fan(GapFollowerPolicy(), None) == FanConfig()


def test_a_policy_for_another_number_of_rays_is_refused(tmp_path, capsys):
    nine = _policy(SensorConfig(laser_rays=9, laser_beam_width_deg=22.5))
    with pytest.raises(ValueError, match=r"reads 9 rays but the scenario's laser has 13 \(laser_rays\)"):
        laser_mismatch(nine, BEAMS)
    ckpt = nine.save(tmp_path / "nine.pt")
    assert eval_main(["--checkpoint", str(ckpt), "--scenario", "primary", "--episodes", "1"]) == 2
    assert "reads 9 rays" in capsys.readouterr().err
    with pytest.raises(ValueError, match="observation's width"):  # the network itself refuses a 13-ray input
        nine.act(np.zeros((1, 16), dtype=np.float32), nine.initial_state(1))


def test_a_checkpoint_from_a_newer_version_is_a_clear_error(tmp_path):
    path = _policy(BEAMS).save(tmp_path / "p.pt")
    payload = torch.load(path, weights_only=False)
    payload["config"]["net"]["rudder_trim_deg"] = 2.0
    torch.save(payload, tmp_path / "newer.pt")
    with pytest.raises(CheckpointError, match="newer version of this project .*rudder_trim_deg"):
        QPolicy.load(tmp_path / "newer.pt")


def test_a_run_does_not_resume_on_a_scenario_whose_laser_changed(tmp_path):
    trainer = Trainer(TrainConfig(env_steps=64, lanes=4, replay_steps=50), tmp_path / "run")
    last = trainer.save("last.pt")
    trainer.resume(last)  # the same laser: fine
    rays = _scenario_copy(tmp_path, "train", "laser_beam_width_deg = 15.0", "laser_beam_width_deg = 0.0")
    other = Trainer(TrainConfig(scenario=str(rays), env_steps=64, lanes=4, replay_steps=50), tmp_path / "run")
    with pytest.raises(ValueError, match="resume with the scenario the run started on"):
        other.resume(last)
