"""Checkpoints as self-contained decision nets for small onboard computers.

``export_torchscript(checkpoint, out)`` writes a TorchScript module ``forward(obs (B, 16) float32,
h (1, B, H)) -> (q (B, 13), h)`` for the UANOA (GRU, H = 128) and DQN (H = 1, passed through) networks.
It runs without this package (``torch.jit.load`` in Python, ``torch::jit::load`` in libtorch C++);
its metadata (algorithm, network config, observation encoding version, source checkpoint hash) travels
inside the file as ``extra/uanoa_meta.json``. ``TorchScriptPolicy.load(path)`` runs such a file behind the
same ``act()/initial_state()/reset_state()`` interface as ``policies.agents.QPolicy`` (greedy actions).

``export_onnx`` needs the ``onnx`` package (not a dependency); without it, it says so.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import zipfile
from pathlib import Path
from typing import List, Tuple

import numpy as np
import torch
from torch import nn

from policies.agents import PRETRAINED_DIR, net_config_from
from policies.base import zero_rows
from policies.checkpoint import CheckpointError
from policies.stacked import quiet_jit
from sim.observation import OBS_ENCODING_VERSION, READABLE_OBS_ENCODING_VERSIONS

META_NAME = "uanoa_meta.json"
META_FORMAT = "uanoa-torchscript"
META_VERSION = 1
FORMATS = ("torchscript", "onnx")


class ExportError(RuntimeError):
    """The export cannot be made; the message says what to do instead."""


class DecisionNet(nn.Module):
    """One decision step of a Q-network: ``(obs (B, R+3), h (1, B, H)) -> (q (B, A), h (1, B, H))``."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor, h: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        q, h_out = self.net(obs.unsqueeze(1), h)
        return q.squeeze(1), h_out


class EnsembleDecisionNet(nn.Module):
    """One decision step of an ensemble (``policies.ensemble.QEnsemble``): ``(obs (B, R+3), h (1, B, ΣS))
    -> (mean q (B, A), h (1, B, ΣS))``, each member's state slice given the command of the mean."""

    def __init__(self, nets: list) -> None:
        super().__init__()
        self.nets = nn.ModuleList(nets)
        self.state_sizes: List[int] = [int(n.initial_hidden(1).shape[-1]) for n in nets]

    def forward(self, obs: torch.Tensor, h: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        parts = torch.split(h, self.state_sizes, dim=-1)
        qs: List[torch.Tensor] = []
        states: List[torch.Tensor] = []
        for i, net in enumerate(self.nets):
            q, state = net(obs.unsqueeze(1), parts[i])
            qs.append(q.squeeze(1))
            states.append(state)
        q = torch.stack(qs).mean(dim=0)
        greedy = q.argmax(dim=-1)
        taken: List[torch.Tensor] = []
        for i, net in enumerate(self.nets):
            taken.append(net.with_action(states[i], greedy))
        return q, torch.cat(taken, dim=-1)


class StackedDecisionNet(nn.Module):
    """``EnsembleDecisionNet``'s step for members of one architecture, run as one batched call
    (``policies.stacked.StackedQNets``): the same inputs and outputs."""

    def __init__(self, stacked: nn.Module) -> None:
        super().__init__()
        self.stacked = stacked

    def forward(self, obs: torch.Tensor, h: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        q, state = self.stacked.vote(obs, h[0])
        return q, state.unsqueeze(0)


def decision_net(policy) -> nn.Module:
    """The eager decision step of a ``QPolicy`` or a ``QEnsemble``."""
    if hasattr(policy, "members"):
        if policy.stacked is not None:
            return StackedDecisionNet(policy.stacked)
        return EnsembleDecisionNet([m.net for m in policy.members])
    return DecisionNet(policy.net)


class _OnnxDecisionNet(DecisionNet):
    """As DecisionNet; the hidden state is copied so that no ONNX output is also an input (DQN)."""

    def forward(self, obs: torch.Tensor, h: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        q, h_out = self.net(obs.unsqueeze(1), h)
        return q.squeeze(1), h_out.clone()


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _load_q_policy(checkpoint: str | Path):
    from policies.ensemble import load_q_policy

    return load_q_policy(checkpoint)  # one net or an ensemble; CheckpointError says what is wrong


def _meta(policy, checkpoint: Path) -> dict:
    from dataclasses import asdict

    from sim.vector_env import RUDDER_ACTIONS_DEG

    hidden = int(policy.initial_state(1).shape[-1])
    return {"format": META_FORMAT, "format_version": META_VERSION, "algo": policy.algo,
            "net": asdict(policy.net_config), "obs_size": policy.net_config.obs_size,
            "n_actions": len(RUDDER_ACTIONS_DEG), "hidden": hidden, "obs_encoding_version": OBS_ENCODING_VERSION,
            "rudder_actions_deg": [float(a) for a in RUDDER_ACTIONS_DEG],
            "source_checkpoint": checkpoint.name, "source_sha256": _sha256(checkpoint),
            "members": len(getattr(policy, "members", [policy]))}


def default_out(checkpoint: str | Path, fmt: str) -> Path:
    """Beside the checkpoint, with .ts or .onnx; for a shipped checkpoint (``policies/pretrained/``, inside
    the package) in the current folder instead."""
    out = Path(checkpoint).with_suffix(".ts" if fmt == "torchscript" else ".onnx")
    return Path(out.name) if out.resolve().parent == PRETRAINED_DIR.resolve() else out


def export_torchscript(checkpoint: str | Path, out: str | Path | None = None) -> Path:
    """Script the checkpoint's network, check it against the eager one, and save it to ``out``."""
    checkpoint = Path(checkpoint)
    policy = _load_q_policy(checkpoint)
    meta = _meta(policy, checkpoint)
    eager = decision_net(policy).eval()
    try:
        with quiet_jit():
            scripted = torch.jit.script(eager)
    except Exception as exc:  # TorchScript's frontend raises many types
        raise ExportError(f"TorchScript cannot compile the {policy.algo} network: {exc}") from exc
    obs = torch.rand(4, meta["obs_size"], generator=torch.Generator().manual_seed(0))
    h = torch.zeros(1, 4, meta["hidden"])
    with torch.no_grad():
        q_e, h_e = eager(obs, h)
        q_s, h_s = scripted(obs, h)
    if not (torch.allclose(q_e, q_s, atol=1e-5) and torch.allclose(h_e, h_s, atol=1e-5)):
        raise ExportError("the scripted network disagrees with the checkpoint; please report this")
    out = Path(out) if out is not None else default_out(checkpoint, "torchscript")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    try:
        with quiet_jit():
            torch.jit.save(scripted, str(tmp), _extra_files={META_NAME: json.dumps(meta, indent=1)})
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)  # a failed save or rename leaves no half file behind
    return out


def onnx_available() -> bool:
    return importlib.util.find_spec("onnx") is not None


def export_onnx(checkpoint: str | Path, out: str | Path | None = None) -> Path:
    """ONNX (opset 17, dynamic batch) with inputs ``obs``, ``h`` and outputs ``q``, ``h_out``."""
    if not onnx_available():
        raise ExportError("ONNX export needs the `onnx` package, which is not installed here (pip install onnx); "
                          "--format torchscript needs nothing beyond torch")
    import onnx

    checkpoint = Path(checkpoint)
    policy = _load_q_policy(checkpoint)
    if hasattr(policy, "members"):
        raise ExportError(f"{checkpoint} holds an ensemble of {len(policy.members)} nets; ONNX export takes one "
                          "net: use --format torchscript")
    meta = _meta(policy, checkpoint)
    out = Path(out) if out is not None else default_out(checkpoint, "onnx")
    out.parent.mkdir(parents=True, exist_ok=True)
    wrapper = _OnnxDecisionNet(policy.net).eval()
    args = (torch.zeros(1, meta["obs_size"]), torch.zeros(1, 1, meta["hidden"]))
    axes = {"obs": {0: "batch"}, "h": {1: "batch"}, "q": {0: "batch"}, "h_out": {1: "batch"}}
    try:
        torch.onnx.export(wrapper, args, str(out), input_names=["obs", "h"], output_names=["q", "h_out"],
                          dynamic_axes=axes, opset_version=17, dynamo=False)
        model = onnx.load(str(out))
        onnx.checker.check_model(model)
        for key, value in meta.items():
            entry = model.metadata_props.add()
            entry.key, entry.value = key, json.dumps(value)
        onnx.save(model, str(out))
    except Exception as exc:
        raise ExportError(f"ONNX export failed: {exc}; use --format torchscript") from exc
    return out


def export(checkpoint: str | Path, fmt: str = "torchscript", out: str | Path | None = None) -> Path:
    if fmt == "torchscript":
        return export_torchscript(checkpoint, out)
    if fmt == "onnx":
        return export_onnx(checkpoint, out)
    raise ExportError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")


def is_torchscript(path: str | Path) -> bool:
    """True for a file written by ``export_torchscript`` (a zip holding ``extra/uanoa_meta.json``)."""
    try:
        with zipfile.ZipFile(path) as z:
            return any(n.endswith(f"/extra/{META_NAME}") for n in z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


class TorchScriptPolicy:
    """An exported decision net behind the ``policies.base.Policy`` interface (greedy actions).

    ``state`` is the hidden state (N, H) float32, as ``QPolicy``'s.
    """

    def __init__(self, module: torch.jit.ScriptModule, meta: dict) -> None:
        self.module = module.eval()
        self.meta = meta
        self.algo = meta["algo"]
        self.name = meta["algo"]
        self.hidden = int(meta["hidden"])
        self.obs_size = int(meta["obs_size"])
        net = net_config_from(meta.get("net"), meta.get("source_checkpoint", "the export"))
        self.memory = net.memory
        self.trained_laser = net.trained_laser
        self.n_rays = net.n_rays
        self.decision_periods = net.decision_periods  # held decisions (uanoa-train --decision-periods)

    @classmethod
    def load(cls, path: str | Path) -> "TorchScriptPolicy":
        """Raises CheckpointError (as checkpoint loading does) with the file and the fix."""
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"TorchScript file {path} does not exist; make one with "
                                  "`uanoa-deploy export --checkpoint CKPT --format torchscript`")
        extra = {META_NAME: ""}
        try:
            with quiet_jit():
                module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        except Exception as exc:  # torch.jit.load raises RuntimeError and others on damaged files
            raise CheckpointError(f"{path} is not a loadable TorchScript file ({type(exc).__name__}: {exc}); "
                                  "export it again with uanoa-deploy export") from exc
        try:
            meta = json.loads(extra[META_NAME] or "null")
        except json.JSONDecodeError:
            meta = None
        if not isinstance(meta, dict) or meta.get("format") != META_FORMAT:
            raise CheckpointError(f"{path} is TorchScript but was not written by uanoa-deploy export (no "
                                  f"{META_NAME}); export the checkpoint with uanoa-deploy export")
        if meta.get("format_version") != META_VERSION:
            raise CheckpointError(f"{path} has export format {meta.get('format_version')}, this version reads "
                                  f"{META_VERSION}; export it again")
        if meta.get("obs_encoding_version") not in READABLE_OBS_ENCODING_VERSIONS:
            raise CheckpointError(f"{path} expects observation encoding v{meta.get('obs_encoding_version')} but "
                                  f"sim.observation is v{OBS_ENCODING_VERSION}; retrain and export again")
        return cls(module, meta)

    def initial_state(self, n: int) -> np.ndarray:
        return np.zeros((n, self.hidden), dtype=np.float32)

    def reset_state(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return zero_rows(state, mask)

    def q_values(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = torch.as_tensor(np.atleast_2d(observation), dtype=torch.float32)
        with torch.no_grad():
            q, h = self.module(obs, torch.as_tensor(state, dtype=torch.float32)[None])
        return q.numpy(), h[0].numpy()

    def act(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, h = self.q_values(observation, state)
        return q.argmax(axis=1), h


def load_any_policy(name: str, checkpoint: str | Path | None = None, seed: int = 0):
    """``policies.registry.make_policy``, except that a TorchScript ``checkpoint`` loads as TorchScriptPolicy.
    Raises CheckpointError / ValueError as make_policy does."""
    if checkpoint is not None and is_torchscript(checkpoint):
        if name not in ("uanoa", "dqn"):
            raise ValueError(f"--checkpoint applies to uanoa/dqn only, not {name!r}")
        policy = TorchScriptPolicy.load(checkpoint)
        if policy.algo != name:
            raise CheckpointError(f"{checkpoint} holds a {policy.algo} policy, not {name}; use policy "
                                  f"{policy.algo}")
        return policy
    from policies.registry import make_policy

    return make_policy(name, checkpoint, seed)
