"""sparsepose: pose-free sparse-view NeRF as a nerfstudio method.

Kept light on purpose: nerfstudio imports this package while it builds its own method registry.
"""

from sparsepose_method.errors import install_excepthook
from sparsepose_method.nerfstudio_compat import allow_nerfstudio_checkpoints

__version__ = "0.1.0"

allow_nerfstudio_checkpoints()
install_excepthook()
