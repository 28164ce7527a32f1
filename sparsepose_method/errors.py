"""User-facing errors: one paragraph saying what is wrong and what to do, never a stack trace."""

from __future__ import annotations

import sys
import textwrap
from types import TracebackType
from typing import Optional, Type


class SparsePoseInputError(ValueError):
    """Bad input from the user (data folder, images, prior, options).

    The message is a complete paragraph: what is wrong, where, and what to do about it. Command-line
    entry points print only this paragraph (see :func:`install_excepthook`).
    """

    def __init__(self, problem: str, remedy: str):
        self.problem = problem.strip()
        self.remedy = remedy.strip()
        super().__init__(f"{self.problem} {self.remedy}")


_previous_hook = sys.excepthook


def _print_input_error(
    exc_type: Type[BaseException], exc: BaseException, traceback: Optional[TracebackType]
) -> None:
    if isinstance(exc, SparsePoseInputError):
        paragraph = textwrap.fill(str(exc), width=100)
        sys.stderr.write(f"\nsparsepose: {paragraph}\n")
        return
    _previous_hook(exc_type, exc, traceback)


def install_excepthook() -> None:
    """Make an uncaught :class:`SparsePoseInputError` print as one paragraph (no traceback).

    Other exceptions keep Python's (or the previously installed) behaviour. Idempotent.
    """
    if sys.excepthook is not _print_input_error:
        global _previous_hook
        _previous_hook = sys.excepthook
        sys.excepthook = _print_input_error
