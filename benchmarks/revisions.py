"""An earlier revision of this repository, checked out beside the working tree for a benchmark that
runs both (``frontend_timing_ab.py``, ``nvs_ab.py``)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def revision_worktree(revision: str) -> Iterator[Path]:
    """A temporary, detached git worktree of ``revision``; removed on leaving the block.

    Its parent holds a link ``shared`` to this repository's ``../shared``, so the revision's scripts find
    the shared scenes where they look for them (``<repo>/../shared``).
    """
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "before"
        shared = ROOT.parent / "shared"
        if shared.exists():
            os.symlink(shared.resolve(), Path(tmp) / "shared")
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), revision], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            yield tree
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False)
