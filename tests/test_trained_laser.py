"""A learned policy records the laser fan it was trained on, and every command that runs it on another
fan says so: the same weights on ideal rays and on 15° beams are different policies (README)."""

from __future__ import annotations

import logging
from pathlib import Path

from companion.cli import policy_fan
from companion.perception import FanConfig
from policies.agents import NetConfig, QPolicy, build_net, pretrained_path
from policies.base import laser_mismatch
from policies.classical import GapFollowerPolicy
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
        trained = QPolicy.load(pretrained_path(algo)).trained_laser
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
    assert policy_fan(GapFollowerPolicy(), None) == FanConfig()
