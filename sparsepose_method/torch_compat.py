"""Let nerfstudio 1.1.5 load its own checkpoints under torch >= 2.6.

torch 2.6 made ``torch.load(weights_only=True)`` the default. nerfstudio's trainer, ``eval_setup``
(ns-render, ns-eval, ns-viewer) and resume call ``torch.load`` without arguments, and their
checkpoints hold numpy scalars written by the learning-rate schedulers, which the weights-only
unpickler rejects. Instead of turning the safety check off, the numpy types that such checkpoints
contain are registered as safe globals; anything else still fails closed.
"""

from __future__ import annotations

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
