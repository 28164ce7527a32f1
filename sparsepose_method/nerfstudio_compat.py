"""Fixes for nerfstudio 1.1.5 that sparsepose applies to itself.

Checkpoint loading under torch >= 2.6: torch 2.6 made ``torch.load(weights_only=True)`` the default. nerfstudio's trainer, ``eval_setup``
(ns-render, ns-eval, ns-viewer) and resume call ``torch.load`` without arguments, and their
checkpoints hold numpy scalars written by the learning-rate schedulers, which the weights-only
unpickler rejects. Instead of turning the safety check off, the numpy types that such checkpoints
contain are registered as safe globals; anything else still fails closed.
"""

from __future__ import annotations

import os
import types
from pathlib import Path

import numpy as np
import torch


def _numpy_checkpoint_globals() -> list:
    scalar = getattr(np.core.multiarray, "scalar", None) if hasattr(np, "core") else None
    dtype_classes = [type(np.dtype(name)) for name in ("float64", "float32", "int64", "int32", "bool")]
    found = [np.dtype, *dtype_classes]
    if scalar is not None:
        found.append(scalar)
    return found


def allow_nerfstudio_checkpoints() -> None:
    """Register the numpy types of nerfstudio checkpoints with ``torch.serialization`` (idempotent)."""
    add_safe_globals = getattr(torch.serialization, "add_safe_globals", None)
    if add_safe_globals is not None:  # torch < 2.4 has no weights-only default to work around
        add_safe_globals(_numpy_checkpoint_globals())


def make_checkpoint_saving_atomic(trainer) -> None:
    """Make ``trainer.save_checkpoint`` never leave a partly written checkpoint where resume looks.

    nerfstudio writes ``step-*.ckpt`` in place, so a run killed while saving leaves a truncated newest
    checkpoint that ``--load-dir`` then picks. Here nerfstudio's own method writes into a staging folder
    beside ``nerfstudio_models/``; the finished file is renamed into place (atomic on one file system)
    and only then are older checkpoints removed when ``save_only_latest_checkpoint`` is set. Applies to
    this trainer instance only.
    """
    original = type(trainer).save_checkpoint

    def save_checkpoint(self, step: int) -> None:
        final_dir: Path = self.checkpoint_dir
        staging = final_dir.parent / ".checkpoint-staging"
        self.checkpoint_dir = staging
        try:
            original(self, step)
        finally:
            self.checkpoint_dir = final_dir
        name = f"step-{step:09d}.ckpt"
        if not (staging / name).exists():  # nerfstudio saves on the main process only
            return
        final_dir.mkdir(parents=True, exist_ok=True)
        os.replace(staging / name, final_dir / name)
        if self.config.save_only_latest_checkpoint:
            for old in final_dir.glob("*.ckpt"):
                if old.name != name:
                    old.unlink()

    trainer.save_checkpoint = types.MethodType(save_checkpoint, trainer)
