"""sparsepose: pose-free sparse-view NeRF as a nerfstudio method.

Kept light on purpose: nerfstudio imports this package while it builds its own method registry.
The harmless-warning filters go in first (stdlib only): every entry point (``ns-train``'s plugin
discovery, the ``sparsepose-*`` commands) imports this package before the nerfstudio code that warns.
"""

from sparsepose_method.quiet_warnings import silence_harmless_warnings

silence_harmless_warnings()

from sparsepose_method.errors import install_excepthook  # noqa: E402
from sparsepose_method.nerfstudio_compat import allow_nerfstudio_checkpoints  # noqa: E402

__version__ = "0.1.0"

allow_nerfstudio_checkpoints()
install_excepthook()
