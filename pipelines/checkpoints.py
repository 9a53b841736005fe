"""Checkpoints of this project's networks: written atomically, read without running code, rebuilt from the file alone.

A pose checkpoint (``<run>/checkpoints/last.pt``, written by ``pipelines.training.loop``) holds the model,
optimiser and scheduler states, the RNG state, the epoch, the resolved config (``config``, ``model_config``),
the training history, the category set (``categories``), the priors' hash (``priors_sha``) and the training
sizes (``size_range``, ``pipelines.data.size_prior``). It is written to a temporary name and renamed, so an
interrupted write never replaces the last good one. Reading it loads tensors and plain data only
(``torch.load(weights_only=True)``): a file from elsewhere that needs any other global is refused before it
runs. The detectors' checkpoints (``pipelines.detection.checkpoint``) are read the same way.
"""

from __future__ import annotations

import hashlib
import pickle
import re
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from common.configtools import from_dict, to_dict
from common.errors import UserError
from common.fileio import atomic_write
from datagen.categories import CategorySet
from model.registry import ModelConfig, build_model
from pipelines.config import PipelineConfig

CHECKPOINT_VERSION = 1


class TrainResult(NamedTuple):
    """What a training leaves: its last checkpoint, the epochs done and whether the time budget stopped it."""

    checkpoint: Path
    epochs: int
    stopped_by_budget: bool


def checkpoint_categories(state: dict, path) -> CategorySet:
    """The category set a checkpoint was trained for (one from before sets were recorded: the NOCS six)."""
    return CategorySet.from_description(state.get("categories"), f"checkpoint {path}: categories")


def priors_sha(priors: np.ndarray) -> str:
    """A short hash of the prior points: a checkpoint is tied to them (the assignment head has one
    output channel per prior point, so other points, or the same in another order, give garbage)."""
    return hashlib.sha256(np.ascontiguousarray(priors, dtype=np.float32).tobytes()).hexdigest()[:16]


def check_priors(state: dict, priors: np.ndarray, what: str) -> None:
    """One clear line when ``priors`` are not the ones the checkpoint was trained with."""
    want = state.get("priors_sha")
    if want is not None and want != priors_sha(priors):
        raise UserError(f"{what} was trained with other priors (sha {want}, these {priors_sha(priors)}): use the "
                        f"priors of its run (priors.npy in the run folder, or priors.source) or retrain")


def save_checkpoint(path: Path, net: torch.nn.Module, opt: torch.optim.Optimizer, sched: Any, epoch: int,
                    cfg: PipelineConfig, history: list[dict], priors: np.ndarray | None = None,
                    size_range: np.ndarray | None = None) -> None:
    """The training state; ``size_range`` (K, 2) the training instances' sizes (``pipelines.data.size_prior``)."""
    state = {
        "version": CHECKPOINT_VERSION, "epoch": epoch, "config": to_dict(cfg), "model_config": to_dict(cfg.model),
        "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
        "torch_rng": torch.get_rng_state(), "history": history, "categories": cfg.categories.describe(),
    }
    if priors is not None:
        state["priors_sha"] = priors_sha(priors)
    if size_range is not None:
        state["size_range"] = np.asarray(size_range, dtype=np.float64).tolist()
    atomic_write(path, lambda p: torch.save(state, p))


def read_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"checkpoint not found: {path}")
    try:
        # weights_only: tensors, and dicts / lists / tuples of str, int, float, bool and None (what this project's
        # checkpoints hold); any other global (the way a pickle runs code) is refused before it runs
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"GLOBAL ([\w.]+) was not an allowed", str(e))
        raise UserError(f"checkpoint {path} needs {found.group(1) if found else 'a global'} to load, beyond the "
                        f"tensors and plain data of a checkpoint; it was not loaded and none of its code ran") from None
    except Exception as e:  # torch raises several types for a damaged file
        raise UserError(f"checkpoint does not load: {path} ({type(e).__name__})") from None
    if not isinstance(state, dict) or "model_config" not in state or "model" not in state:
        raise UserError(f"not a checkpoint of this project: {path}")
    return state


def history_minutes(history: list[dict]) -> float:
    """The training minutes of a checkpoint's history: the sum of its epochs' ``seconds``."""
    return sum(float(h.get("seconds", 0.0)) for h in history) / 60


def load_model(path: str | Path) -> tuple[torch.nn.Module, ModelConfig, dict]:
    """Rebuilds the network from a checkpoint alone; returns (net in eval mode, its config, the state)."""
    state = read_checkpoint(path)
    mcfg = from_dict(ModelConfig, state["model_config"], f"{path}: model_config")
    net = build_model(mcfg)
    load_weights(net, state["model"], path)
    return net.eval(), mcfg, state


def load_weights(net: torch.nn.Module, weights: dict, path: str | Path) -> None:
    mine = net.state_dict()
    missing = [k for k in mine if k not in weights]
    extra = [k for k in weights if k not in mine]
    shaped = [k for k in mine if k in weights and tuple(weights[k].shape) != tuple(mine[k].shape)]
    if missing or extra or shaped:
        what = (f"missing {missing[0]}" if missing else f"unexpected {extra[0]}" if extra else
                f"{shaped[0]} has shape {tuple(weights[shaped[0]].shape)}, expected {tuple(mine[shaped[0]].shape)}")
        raise UserError(f"checkpoint {path} is from another architecture ({what})")
    net.load_state_dict(weights)
