"""Checkpoint files: the network weights with the config that built them and the observation
encoding they expect. Loading rejects anything else with a message that says what to do."""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from sim.observation import OBS_ENCODING_VERSION, READABLE_OBS_ENCODING_VERSIONS

FORMAT = "uanoa-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the fix."""


def save_checkpoint(path: str | Path, algo: str, config: dict, model_state: dict, extra: dict | None = None) -> Path:
    """Write atomically (temporary file, then rename) so a crash never leaves half a checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "algo": algo, "config": config,
               "obs_encoding_version": OBS_ENCODING_VERSION, "model": model_state, **(extra or {})}
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a folder; pass --checkpoint with a file in it, e.g. "
                              f"{path / 'final_ema.pt'} of a uanoa-train run")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist; pass --checkpoint with a file written by "
                              "uanoa-train (uanoa-eval, uanoa-sitl and uanoa-companion use the shipped one "
                              "when it is left out)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except (pickle.UnpicklingError, EOFError, RuntimeError, zipfile.BadZipFile, io.UnsupportedOperation,
            ValueError, AttributeError, ImportError) as exc:
        raise CheckpointError(f"checkpoint {path} is corrupted or not a torch file ({type(exc).__name__}: "
                              f"{exc}); retrain or restore it from policies/pretrained/") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        hint = (" (a TorchScript export runs in uanoa-companion and uanoa-sitl; evaluate the .pt it came from)"
                if path.suffix == ".ts" else "")
        raise CheckpointError(f"{path} is not a UANOA checkpoint (no '{FORMAT}' header); use a file written "
                              f"by uanoa-train{hint}")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format {payload.get('format_version')}, this version "
                              f"reads {FORMAT_VERSION}; retrain with this version")
    if payload.get("obs_encoding_version") not in READABLE_OBS_ENCODING_VERSIONS:
        raise CheckpointError(f"{path} was trained on observation encoding v{payload.get('obs_encoding_version')}"
                              f" but sim.observation is v{OBS_ENCODING_VERSION}; retrain the policy")
    for key in ("algo", "config", "model"):
        if key not in payload:
            raise CheckpointError(f"{path} lacks '{key}'; it is damaged, retrain")
    return payload
