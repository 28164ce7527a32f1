"""Choosing training and held-out views (the standard sparse-view protocols)."""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import numpy as np

from sparsepose_method.errors import SparsePoseInputError


def every_nth(num_views: int, step: int) -> List[int]:
    """LLFF hold-out convention: indices ``0, step, 2 step, ...`` (empty when ``step <= 0``)."""
    return list(range(0, num_views, step)) if step > 0 else []


def spread_evenly(pool: Sequence[int], count: int) -> List[int]:
    """``count`` entries of ``pool`` at evenly spaced positions, first and last included."""
    if count > len(pool):
        raise ValueError(f"cannot pick {count} of {len(pool)}")
    if count == 1:
        return [pool[len(pool) // 2]]
    positions = np.linspace(0, len(pool) - 1, count).round().astype(int)
    return [pool[i] for i in positions]


def parse_view_spec(spec: Sequence[str], names: Sequence[str]) -> tuple[Optional[int], Optional[List[int]]]:
    """Read a ``--train-views`` value.

    ``("3",)`` is a count; ``("25", "22", "28")`` or ``("7,",)`` are indices; file names select by
    name; ``("all",)`` is every view. Returns ``(count, None)``, ``(None, indices)`` or ``(None, None)``
    for all.
    """
    tokens = [t for item in spec for t in str(item).replace(",", " , ").split()]
    explicit = "," in tokens
    tokens = [t for t in tokens if t != ","]
    if tokens == ["all"] or not tokens:
        return None, None
    if len(tokens) == 1 and not explicit and tokens[0].isdigit():
        return int(tokens[0]), None
    indices = []
    for token in tokens:
        if token.lstrip("-").isdigit():
            indices.append(int(token))
            continue
        matches = [i for i, n in enumerate(names) if n == token or n.split("/")[-1] == token]
        if len(matches) != 1:
            raise SparsePoseInputError(
                f"--train-views names {token!r}, which is {'not' if not matches else 'not uniquely'} an image of this scene.",
                f"Use image file names from the scene ({', '.join(list(names)[:4])}, ...) or indices.",
            )
        indices.append(matches[0])
    return None, indices


def split_views(
    names: Sequence[str],
    train_spec: Sequence[str],
    test_every: int = 8,
    test_indices: Sequence[int] = (),
    predefined: Optional[Dict[str, List[int]]] = None,
) -> Dict[str, List[int]]:
    """Indices of the ``train`` and ``test`` views (``val`` is the same as ``test``).

    Test views: ``test_indices`` if given, else the predefined ``test`` split (Blender), else every
    ``test_every``-th view (LLFF). Training views come from the rest (the predefined ``train`` split
    when there is one) by :func:`parse_view_spec`; a count is spread evenly over that pool. When the
    scene has no view to hold out, ``test`` is the training views themselves.

    Raises:
        SparsePoseInputError: a requested view is out of range, is a test view, is repeated, or
            more views are requested than exist.
    """
    num = len(names)
    predefined = predefined or {}
    if test_indices:
        test = list(test_indices)
    elif "test" in predefined:
        test = list(predefined["test"])
    else:
        test = every_nth(num, test_every) if num > 3 else []
    test_set = set(test)
    pool = list(predefined["train"]) if "train" in predefined else [i for i in range(num) if i not in test_set]
    # Indices address the scene's image list, or transforms_train.json where a train split is given.
    addressable = list(pool) if "train" in predefined else list(range(num))
    count, indices = parse_view_spec(train_spec, [names[i] for i in addressable])
    if indices is not None:
        bad = [i for i in indices if not 0 <= i < len(addressable)]
        if bad:
            raise SparsePoseInputError(
                f"--train-views asks for view(s) {bad}, but there are {len(addressable)} candidate images "
                f"(indices 0..{len(addressable) - 1}).",
                "Use indices into the scene's image list sorted by file name (Blender: into transforms_train.json).",
            )
        indices = [addressable[i] for i in indices]
    if count is not None:
        if count < 1 or count > len(pool):
            raise SparsePoseInputError(
                f"{count} training views were requested but this scene has only {len(pool)} views available for "
                f"training ({num} images, {len(test)} held out for testing).",
                "Ask for fewer views with --train-views, or add images.",
            )
        train = spread_evenly(pool, count)
    elif indices is not None:
        if len(set(indices)) != len(indices):
            raise SparsePoseInputError(f"--train-views repeats a view: {indices}.", "List each view once.")
        overlap = sorted(set(indices) & test_set)
        if overlap:
            raise SparsePoseInputError(
                f"--train-views includes held-out test view(s) {[names[i] for i in overlap]}.",
                "Pick other views, or change the held-out set with --test-every / --test-views.",
            )
        train = list(indices)
    else:
        train = pool
    if not test:
        test = list(train)
    return {"train": train, "val": list(test), "test": list(test)}
