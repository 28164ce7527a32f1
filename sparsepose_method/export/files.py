"""Writing exports without ever replacing a user's file, and without leaving half-written ones."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from sparsepose_method.errors import SparsePoseInputError


def _default_mode(kind: int) -> int:
    """``kind`` (0o777 folders, 0o666 files) under the process umask: what open()/mkdir() would give.

    tempfile creates private (0o700/0o600) entries; exports are ordinary user files.
    """
    umask = os.umask(0)
    os.umask(umask)
    return kind & ~umask


def refuse_existing(path: Path) -> Path:
    """``path`` as an absolute path; raises when something is already there (exports never overwrite)."""
    path = Path(path).absolute()
    if path.exists() or path.is_symlink():
        raise SparsePoseInputError(
            f"{path} already exists.",
            "Choose a new output path (exports never overwrite), or move that one away yourself.",
        )
    return path


@contextlib.contextmanager
def new_folder(out_dir: Path) -> Iterator[Path]:
    """Yield a hidden staging folder beside ``out_dir``; on success it is renamed to ``out_dir``.

    ``out_dir`` must not exist. On an exception the staging folder is removed, so a failed export leaves
    nothing behind; the rename fails rather than replace a folder created meanwhile.
    """
    out_dir = refuse_existing(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    try:
        yield staging
        os.chmod(staging, _default_mode(0o777))
        os.rename(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


@contextlib.contextmanager
def new_file(path: Path) -> Iterator[Path]:
    """Yield a temporary path (same folder and suffix as ``path``); on success it becomes ``path``.

    The final step is a hard link, which fails instead of replacing a file created meanwhile.
    """
    path = refuse_existing(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.stem}.partial-", suffix=path.suffix, dir=path.parent)
    os.close(handle)
    temporary_path = Path(temporary)
    try:
        yield temporary_path
        os.chmod(temporary_path, _default_mode(0o666))
        os.link(temporary_path, path)
    finally:
        temporary_path.unlink(missing_ok=True)
