"""``uanoa-sitl``: evaluate the companion end to end, SITL style, and report uanoa-eval's metrics.

Episode i (seed S + i) starts the MAVLink simulator (``python -m sim.mavlink.cli``) and the companion
(``python -m companion.cli --arm``) as two processes talking over TCP, waits for the simulator's result
JSON (goal, collision or timeout, measured on the simulator's ground truth), then stops both. The
report has the keys of ``uanoa-eval`` (``policies.evaluate.summarise``): success_rate, collision_rate,
timeout_rate, mean_distance_sailed_m, mean_closest_distance_to_goal_m, rudder_switch_rate,
path_efficiency, episodes. Episode i meets the same map as ``uanoa-eval --seed S`` episode i.

    uanoa-sitl --scenario primary --episodes 20 --seed 0 --speedup 10 --policy uanoa --json sitl.json
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from companion.controller import stale_limit_s
from companion.help_format import DefaultsHelpFormatter
from companion.policy_runtime import POLICY_NAMES
from sim.atomic_file import write_text_atomic
from sim.boat import CRUISE_SPEED_MPS
from sim.cli_paths import output_file, output_folder
from sim.vector_env import DECISION_PERIOD_S

log = logging.getLogger("uanoa.sitl")
REPO_ROOT = Path(__file__).resolve().parents[1]
RECORD_KEYS = ("outcome", "steps", "distance_sailed_m", "closest_distance_to_goal_m", "rudder_switches",
               "shortest_path_m", "start_goal_distance_m", "sim_time_s", "final_distance_to_goal_m")


@dataclass(frozen=True)
class SitlConfig:
    """One ``uanoa-sitl`` run."""

    scenario: str
    episodes: int = 1
    seed: int = 0
    speedup: float = 10.0
    policy: str = "uanoa"
    checkpoint: str | None = None
    jobs: int = 1
    png_dir: str | None = None
    log_dir: str | None = None
    episode_timeout_s: float | None = None  # wall clock; None: from the scenario's step limit
    start_speed_mps: float = CRUISE_SPEED_MPS  # the training env starts every episode at cruise speed
    companion_args: tuple[str, ...] = ()
    gcs_outputs: tuple[str, ...] = ()  # udp:HOST:PORT outputs of the simulator, for a ground station
    signing_key: str | None = None  # key file: both processes sign, the companion requires signed input


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(cmd: list[str], log_path: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
    with open(log_path, "ab") as f:
        return subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=f, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)


def _stop(proc: subprocess.Popen | None, grace_s: float = 5.0) -> None:
    """SIGTERM (the companion releases its channels on it), SIGKILL after ``grace_s``."""
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(grace_s)


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def sim_command(scenario: str, seed: int, port: int, speedup: float, result_json: Path,
                extra: tuple[str, ...] = ()) -> list[str]:
    return [sys.executable, "-m", "sim.mavlink.cli", "--scenario", scenario, "--seed", str(seed),
            "--master", f"tcp:127.0.0.1:{port}", "--speedup", f"{speedup:g}", "--result-json", str(result_json),
            *extra]


def companion_command(port: int, policy: str, checkpoint: str | None, extra: tuple[str, ...] = (),
                      speedup: float = 1.0) -> list[str]:
    """The companion against a simulator at ``speedup``, with the stale limits of ``stale_limit_s``;
    ``extra`` options come after, so theirs win."""
    limit = f"{stale_limit_s(speedup):g}"
    cmd = [sys.executable, "-m", "companion.cli", "--connect", f"tcp:127.0.0.1:{port}", "--policy", policy, "--arm",
           "--sensor-stale", limit, "--position-stale", limit]
    if checkpoint:
        cmd += ["--checkpoint", str(checkpoint)]
    return cmd + list(extra)


def signing_args(key_file: str | None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(simulator options, companion options) for MAVLink 2 signing with ``key_file`` (none without one)."""
    if not key_file:
        return (), ()
    return ("--signing-key", key_file), ("--signing-key", key_file, "--require-signing")


def wait_ready(proc: subprocess.Popen, log_path: Path, timeout_s: float = 60.0) -> None:
    """Until the simulator logs ``ready:`` (it listens from then on)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"simulator exited with {proc.returncode}:\n{_read(log_path)[-2000:]}")
        if "ready:" in _read(log_path):
            return
        time.sleep(0.05)
    raise TimeoutError(f"simulator not ready after {timeout_s:.0f} s:\n{_read(log_path)[-2000:]}")


def run_episode(cfg: SitlConfig, index: int, workdir: Path, step_limit: int) -> dict:
    """One episode: both processes up, wait for the result, both down. Returns its record."""
    seed = cfg.seed + index
    port = free_port()
    result_path = workdir / f"result-{seed}.json"
    sim_log, comp_log = workdir / f"sim-{seed}.log", workdir / f"companion-{seed}.log"
    comp_stats = workdir / f"companion-stats-{seed}.json"
    timeout_s = cfg.episode_timeout_s or (step_limit * DECISION_PERIOD_S / cfg.speedup * 3.0 + 60.0)
    t0 = time.monotonic()
    sim = companion = None
    record: dict = {"seed": seed}
    try:
        params = workdir / f"params-{seed}.parm"
        params.write_text(f"# uanoa-sitl: like the training env, start at {cfg.start_speed_mps:g} m/s\n"
                          f"SIM_START_SPD,{cfg.start_speed_mps:g}\n")
        gcs = tuple(a for out in cfg.gcs_outputs for a in ("--out", out))
        sim_sign, comp_sign = signing_args(cfg.signing_key)
        sim = _start(sim_command(cfg.scenario, seed, port, cfg.speedup, result_path,
                                 ("--params", str(params), *gcs, *sim_sign)), sim_log)
        # both start at once (their imports overlap); the companion retries until the simulator listens
        companion = _start(companion_command(port, cfg.policy, cfg.checkpoint,
                                             (*cfg.companion_args, *comp_sign, "--stats-json", str(comp_stats)),
                                             cfg.speedup),
                           comp_log)
        wait_ready(sim, sim_log)
        while not result_path.exists():
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"no result after {timeout_s:.0f} s wall")
            if sim.poll() is not None:
                raise RuntimeError(f"simulator exited with {sim.returncode}:\n{_read(sim_log)[-2000:]}")
            if companion.poll() is not None:
                raise RuntimeError(f"companion exited with {companion.returncode}:\n{_read(comp_log)[-2000:]}")
            time.sleep(0.05)
        result = json.loads(result_path.read_text())
        record.update({k: result.get(k) for k in RECORD_KEYS})
        record["shortest_path_m"] = _number(record["shortest_path_m"])
        record["trajectory"] = result.get("trajectory", [])
    except (RuntimeError, TimeoutError, OSError, ValueError) as exc:
        kept = f"logs: {sim_log}, {comp_log}" if cfg.log_dir else "rerun with --log-dir DIR to keep the logs"
        log.warning("episode seed %d failed: %s (%s)", seed, exc, kept)
        record.update(outcome="error", error=str(exc).splitlines()[0], steps=0, distance_sailed_m=math.nan,
                      closest_distance_to_goal_m=math.nan, rudder_switches=0, shortest_path_m=math.nan,
                      trajectory=[])
    finally:
        _stop(companion)
        _stop(sim)
    record["companion_failsafes"] = companion_failsafes(comp_stats)
    if record["companion_failsafes"]:
        # a failsafe (stale fan or position) held the rudder amidships: the outcome is not the policy's alone
        log.warning("episode seed %d: the companion failsafed %d time(s) (log: %s); on a loaded machine, "
                    "lower --speedup", seed, record["companion_failsafes"], comp_log)
    record["wall_time_s"] = round(time.monotonic() - t0, 3)
    log.info("seed %d: %s in %d steps (%.1f s wall)", seed, record["outcome"], record.get("steps") or 0,
             record["wall_time_s"])
    return record


def companion_failsafes(stats_path: Path) -> int | None:
    """The failsafe count the companion wrote at exit (``--stats-json``); None where it wrote none."""
    try:
        return int(json.loads(stats_path.read_text())["failsafes"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _number(v) -> float:
    return math.nan if v is None else float(v)


def summarise(records: list[dict]) -> dict:
    """uanoa-eval's metrics over the episodes that ran (episodes that failed to run are counted apart)."""
    from policies.evaluate import summarise as eval_summarise

    ran = [r for r in records if r["outcome"] != "error"]
    out = eval_summarise(ran) if ran else {"n_episodes": 0}
    out["n_errors"] = len(records) - len(ran)
    out["n_failsafed"] = sum(1 for r in ran if r.get("companion_failsafes"))
    return out


def save_pngs(cfg: SitlConfig, records: list[dict]) -> list[Path]:
    """One PNG per episode: the scenario's world of that seed and the track the simulator recorded."""
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np

    from sim.render import save_trajectory_png
    from sim.scenario import generate_world, load_scenario
    from sim.vector_env import seed_generator

    scenario = load_scenario(cfg.scenario)
    paths = []
    for r in records:
        if not r.get("trajectory"):
            continue
        world = generate_world(scenario, seed_generator(r["seed"]))
        title = f"{scenario.name} seed {r['seed']}: {cfg.policy} via MAVLink, {r['outcome']}"
        path = Path(cfg.png_dir) / f"sitl-{scenario.name}-{cfg.policy}-seed{r['seed']}.png"
        paths.append(save_trajectory_png(path, world, [np.asarray(r["trajectory"], dtype=float)], title))
    return paths


def run(cfg: SitlConfig) -> dict:
    from sim.scenario import load_scenario

    step_limit = load_scenario(cfg.scenario).step_limit
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="uanoa-sitl-") as tmp:
        workdir = (Path(cfg.log_dir) if cfg.log_dir else Path(tmp)).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        with ThreadPoolExecutor(max_workers=max(1, cfg.jobs)) as pool:
            records = list(pool.map(lambda i: run_episode(cfg, i, workdir, step_limit), range(cfg.episodes)))
    if cfg.png_dir:
        save_pngs(cfg, records)
    for r in records:
        r.pop("trajectory", None)
    return {"policy": cfg.policy, "scenario": cfg.scenario, "seed": cfg.seed, "speedup": cfg.speedup,
            "via": "mavlink-sitl", "wall_s": round(time.monotonic() - t0, 2), **summarise(records),
            "episodes": records}


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_json_safe(x) for x in v]
    return v


def gcs_output(text: str) -> str:
    """argparse type: a UDP output of the simulator's telemetry (``uanoa-sim --out``), ``udp:HOST:PORT``."""
    from sim.mavlink.links import parse_endpoint

    try:
        endpoint = parse_endpoint(text, "udpout")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc}; a ground station listens on e.g. udp:127.0.0.1:14550") from None
    if endpoint.kind != "udpout" or not 1 <= endpoint.port <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: the simulator sends to a ground station over UDP, "
                                         "udp:HOST:PORT with a port from 1 to 65535 (e.g. udp:127.0.0.1:14550)")
    return text


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uanoa-sitl", description=__doc__.split("\n\n")[0],
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--scenario", required=True, help="shipped scenario name or path of a .toml file")
    p.add_argument("--episodes", type=int, default=1, help="episodes to sail, one seed each")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (episode i: seed + i)")
    p.add_argument("--speedup", type=float, default=10.0, help="simulation speed over real time")
    p.add_argument("--policy", choices=POLICY_NAMES, default="uanoa", help="which policy the companion runs")
    p.add_argument("--checkpoint", help="checkpoint for uanoa/dqn (default: the shipped one)")
    p.add_argument("--jobs", type=int, default=1, help="episodes run at once (each is two processes)")
    p.add_argument("--json", type=output_file(), required=True, metavar="OUT",
                   help="write the metrics and episode records here")
    p.add_argument("--png-dir", type=output_folder, help="write one trajectory PNG per episode here")
    p.add_argument("--log-dir", type=output_folder, help="keep the simulator and companion logs and results here")
    p.add_argument("--start-speed", type=float, default=CRUISE_SPEED_MPS,
                   help="surge speed (m/s) the boat has at arming (SIM_START_SPD), as in the training env")
    p.add_argument("--gcs", type=gcs_output, action="append", default=[], metavar="udp:HOST:PORT",
                   help="also send the simulator's telemetry here, for a ground station (repeatable), "
                        "e.g. udp:127.0.0.1:14550 for QGroundControl or MAVProxy")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing: both the simulator and the companion sign with this key file (32 raw "
                        "bytes or a passphrase); the companion ignores unsigned input")
    p.add_argument("--episode-timeout", type=float, default=None,
                   help="wall seconds per episode before it counts as an error (default: from the step limit)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.episodes < 1 or args.speedup <= 0 or args.seed < 0 or args.jobs < 1:
        print("uanoa-sitl: --episodes and --jobs must be >= 1, --speedup > 0 and --seed >= 0", file=sys.stderr)
        return 2
    from companion.policy_runtime import PolicyLoadError, load_policy
    from policies.base import laser_mismatch
    from sim.scenario import ScenarioError, load_scenario

    from sim.mavlink.signing import SigningKeyError, load_key

    try:
        sensors = load_scenario(args.scenario).sensors
        policy = load_policy(args.policy, args.checkpoint)  # fail here, not in every episode
        if args.signing_key:
            load_key(args.signing_key)
        warning = laser_mismatch(policy, sensors)
    except (ScenarioError, PolicyLoadError, SigningKeyError, ValueError) as exc:
        print(f"uanoa-sitl: {exc}", file=sys.stderr)
        return 2
    if warning:
        print(f"uanoa-sitl: warning: {warning}", file=sys.stderr)
    scenario = str(Path(args.scenario).resolve()) if Path(args.scenario).is_file() else args.scenario
    checkpoint = str(Path(args.checkpoint).resolve()) if args.checkpoint else None
    cfg = SitlConfig(scenario, episodes=args.episodes, seed=args.seed, speedup=args.speedup, policy=args.policy,
                     checkpoint=checkpoint, jobs=args.jobs, png_dir=args.png_dir, log_dir=args.log_dir,
                     episode_timeout_s=args.episode_timeout, start_speed_mps=args.start_speed,
                     gcs_outputs=tuple(args.gcs),
                     signing_key=str(Path(args.signing_key).resolve()) if args.signing_key else None)
    result = _json_safe(run(cfg))
    print(json.dumps({k: v for k, v in result.items() if k != "episodes"}, indent=2))
    write_text_atomic(args.json, json.dumps(result, indent=2))
    return 0 if result.get("n_errors", 0) == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
