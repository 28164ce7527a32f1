"""The harmless-warning filters are narrow: each silences its own warning, and the same category from
another module, or another message from the same module, still shows; in-process and through
``PYTHONWARNINGS`` alike."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from sparsepose_method.quiet_warnings import HARMLESS_WARNINGS, pythonwarnings_value, silence_harmless_warnings

MODULE_FILE = Path(__file__).resolve().parents[1] / "sparsepose_method" / "quiet_warnings.py"


def shown_after_filters(category, message, module) -> bool:
    """Whether a warning attributed to ``module`` still shows once the filters are installed (everything
    else set to show always)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        silence_harmless_warnings()
        warnings.warn_explicit(message, category, filename="somewhere.py", lineno=1, module=module)
    return len(caught) == 1


@pytest.mark.parametrize("known", HARMLESS_WARNINGS, ids=lambda k: f"{k.module}:{k.message_start[:30]}")
def test_each_filter_silences_its_warning_and_nothing_beside_it(known):
    full_message = known.message_start + " and the rest of torch's sentence."
    assert not shown_after_filters(known.category, full_message, known.module)
    assert shown_after_filters(known.category, "Something else is deprecated.", known.module)
    assert shown_after_filters(known.category, full_message, "sparsepose_method.model.model")
    assert shown_after_filters(known.category, full_message, known.module + "_other")
    other_category = DeprecationWarning if known.category is not DeprecationWarning else UserWarning
    assert shown_after_filters(other_category, full_message, known.module)


def test_message_starts_fit_pythonwarnings():
    """``PYTHONWARNINGS`` splits on ``,`` and ``:``; a message start holding either would break the value."""
    for known in HARMLESS_WARNINGS:
        assert known.message_start and not set(known.message_start) & {",", ":"}, known
        assert known.module and known.category is not Warning, known


def test_pythonwarnings_value_selects_the_same_warnings():
    """The value that scripts/demo.sh exports, printed by running the file on its own (as the script
    does), silences the known warnings in a fresh interpreter and leaves a neighbour shown."""
    value = subprocess.run(
        [sys.executable, str(MODULE_FILE)], check=True, capture_output=True, text=True
    ).stdout.strip()
    assert value == pythonwarnings_value()
    known = HARMLESS_WARNINGS[0]
    probe = (
        "import warnings\n"
        f"warnings.warn_explicit({known.message_start + ' etc.'!r}, {known.category.__name__}, 'x.py', 1, "
        f"module={known.module!r})\n"
        f"warnings.warn_explicit('another message', {known.category.__name__}, 'x.py', 2, module={known.module!r})\n"
    )
    env = {**os.environ, "PYTHONWARNINGS": value}
    stderr = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True).stderr
    assert "another message" in stderr
    assert known.message_start not in stderr
