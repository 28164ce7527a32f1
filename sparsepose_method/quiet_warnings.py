"""The deprecation warnings nerfstudio 1.1.5 triggers in torch 2.14, silenced one by one.

A newcomer's ``make demo`` printed dozens of them (each per process): nerfstudio calls torch APIs that
torch has deprecated but still runs the same way, so they say nothing about the user's run and bury
the plugin's own messages. Each entry names the warning's category, the exact module it is attributed
to and the start of its message, so the same kind of warning from anywhere else (sparsepose included),
or another message from the same module, still shows. Nothing here is a blanket filter.

Stdlib only, so that ``sparsepose_method/__init__.py`` can install the filters before anything imports
nerfstudio, and so that this file runs on its own: ``python sparsepose_method/quiet_warnings.py``
prints the same filters as a ``PYTHONWARNINGS`` value, for nerfstudio's own commands (``ns-train``,
``ns-render``, ``ns-eval``), which import the deprecated code before they load the plugin.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from typing import Tuple, Type


@dataclass(frozen=True)
class HarmlessWarning:
    """One known warning: ``category`` attributed to ``module`` whose message starts with ``message_start``.

    Matching follows Python's ``-W`` / ``PYTHONWARNINGS`` rules, so both forms select the same warnings:
    the module must match exactly, the message start literally and case-insensitively. The message
    start must not contain ``:`` or ``,`` (the ``PYTHONWARNINGS`` separators).
    """

    category: Type[Warning]
    module: str
    message_start: str
    why: str


HARMLESS_WARNINGS: Tuple[HarmlessWarning, ...] = (
    HarmlessWarning(
        UserWarning,
        "nerfstudio.cameras.cameras",
        "Using a non-tuple sequence for multidimensional indexing is deprecated",
        "Cameras._generate_rays_from_coords indexes fx, cx, camera_to_worlds with a list of index tensors, "
        "which torch 2.14 still reads as a tuple; it fires on every ray batch of training, evaluation and rendering",
    ),
    HarmlessWarning(
        FutureWarning,
        "nerfstudio.field_components.activations",
        "`torch.cuda.amp.custom_fwd(args...)` is deprecated",
        "nerfstudio's trunc_exp autograd function, decorated through the old alias at import; the alias still works",
    ),
    HarmlessWarning(
        FutureWarning,
        "nerfstudio.field_components.activations",
        "`torch.cuda.amp.custom_bwd(args...)` is deprecated",
        "the backward half of the same decorator",
    ),
    HarmlessWarning(
        FutureWarning,
        "torch.jit._script",
        "`torch.jit.script` is deprecated",
        "nerfstudio scripts two helpers of cameras/camera_utils.py at import; torch attributes it to torch.jit "
        "itself, so this also quiets it for anything else that scripts (sparsepose does not)",
    ),
    HarmlessWarning(
        UserWarning,
        "nerfstudio.utils.writer",
        "Converting a tensor with requires_grad=True to a scalar may lead to unexpected behavior",
        "nerfstudio's Trainer hands its loss dictionary (tensors still in the graph) to the writer, which takes "
        "float() of each for the log; the value is the same, for every nerfstudio method, once per run",
    ),
    HarmlessWarning(
        UserWarning,
        "nerfstudio.cameras.camera_utils",
        "To copy construct from a tensor",
        "ns-render's interpolated trajectory builds its poses with torch.tensor() of a list of tensors; the "
        "copy is the same, once per rendered path",
    ),
    HarmlessWarning(
        FutureWarning,
        "torchmetrics.utilities.prints",
        "Importing `spectral_angle_mapper` from `torchmetrics.functional` was deprecated",
        "torchmetrics' functional package announces a future move of one metric on import (nerfstudio's "
        "evaluation imports the package); nothing here uses that metric",
    ),
    HarmlessWarning(
        FutureWarning,
        "nerfstudio.engine.trainer",
        "`torch.cuda.amp.GradScaler(args...)` is deprecated",
        "nerfstudio's Trainer builds its grad scaler (disabled on a CPU) through the old alias, once per run",
    ),
)


def silence_harmless_warnings() -> None:
    """Add an "ignore" filter for each of :data:`HARMLESS_WARNINGS` to this process (idempotent: the
    warnings module drops a filter that is already there before adding it again)."""
    for known in HARMLESS_WARNINGS:
        warnings.filterwarnings(
            "ignore",
            message=re.escape(known.message_start),
            category=known.category,
            module=re.escape(known.module) + r"\Z",
        )


def pythonwarnings_value() -> str:
    """The same filters as a ``PYTHONWARNINGS`` value (``ignore:message:category:module``, comma-separated)."""
    return ",".join(
        f"ignore:{known.message_start}:{known.category.__name__}:{known.module}" for known in HARMLESS_WARNINGS
    )


if __name__ == "__main__":
    print(pythonwarnings_value())
