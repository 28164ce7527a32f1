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


def view_tokens(spec: Sequence[object]) -> tuple[List[str], bool]:
    """The entries of a ``--train-views`` / ``--test-views`` value, split at commas and spaces, and
    whether a comma was written (``7,`` is the index 7, not the count 7)."""
    tokens = [t for item in spec for t in str(item).replace(",", " , ").split()]
    return [t for t in tokens if t != ","], "," in tokens


def nearest_names(token: str, names: Sequence[str], count: int = 3) -> List[str]:
    """The ``count`` names of ``names`` most like ``token`` (difflib's ratio, on the whole name or its file
    name, whichever is closer), best first. Convention: no names give an empty list."""
    import difflib

    def likeness(name: str) -> float:
        return max(difflib.SequenceMatcher(None, token, n).ratio() for n in (name, name.split("/")[-1]))

    return sorted(names, key=lambda n: -likeness(n))[:count]


def resolve_views(tokens: Sequence[str], names: Sequence[str], option: str) -> List[int]:
    """Indices into ``names`` of view tokens: an integer is an index, anything else a file name (the
    whole name or its last part, e.g. ``r_2.png`` for ``train/r_2.png``) that must name exactly one view.

    Raises:
        SparsePoseInputError: a name matching no view (the nearest names are listed) or several.
    """
    indices = []
    for token in tokens:
        if token.lstrip("-").isdigit():
            indices.append(int(token))
            continue
        matches = [i for i, n in enumerate(names) if n == token or n.split("/")[-1] == token]
        if not matches:
            raise SparsePoseInputError(
                f"{option} names {token!r}, which is not an image of this scene; the nearest names are "
                f"{', '.join(nearest_names(token, names))}.",
                f"Use image file names from the scene or indices into its image list sorted by name (0..{len(names) - 1}).",
            )
        if len(matches) > 1:
            raise SparsePoseInputError(
                f"{option} names {token!r}, which {len(matches)} images of this scene are called "
                f"({', '.join(names[i] for i in matches[:4])}).",
                "Give the name with its folder as listed, or an index.",
            )
        indices.append(matches[0])
    return indices


def parse_view_spec(spec: Sequence[str], names: Sequence[str]) -> tuple[Optional[int], Optional[List[int]]]:
    """Read a ``--train-views`` value.

    ``("3",)`` is a count; ``("25", "22", "28")`` or ``("7,",)`` are indices; file names select by
    name (:func:`resolve_views`); ``("all",)`` is every view. Returns ``(count, None)``, ``(None,
    indices)`` or ``(None, None)`` for all.
    """
    tokens, explicit = view_tokens(spec)
    if tokens == ["all"] or not tokens:
        return None, None
    if len(tokens) == 1 and not explicit and tokens[0].isdigit():
        return int(tokens[0]), None
    return None, resolve_views(tokens, names, "--train-views")


def split_views(
    names: Sequence[str],
    train_spec: Sequence[str],
    test_every: int = 8,
    test_indices: Sequence[object] = (),
    predefined: Optional[Dict[str, List[int]]] = None,
) -> Dict[str, List[int]]:
    """Indices of the ``train`` and ``test`` views (``val`` is the same as ``test``).

    Test views: ``test_indices`` if given (indices into ``names`` or file names, as
    :func:`resolve_views` reads them), else the predefined ``test`` split (Blender), else every
    ``test_every``-th view (LLFF). Training views come from the rest (the predefined ``train`` split
    when there is one) by :func:`parse_view_spec`; a count is spread evenly over that pool. When the
    scene has no view to hold out, ``test`` is the training views themselves.

    Raises:
        SparsePoseInputError: a requested view is out of range, is not a view of the scene, is a test
            view, is repeated, or more views are requested than exist.
    """
    num = len(names)
    predefined = predefined or {}
    test_tokens = view_tokens(test_indices)[0]
    if test_tokens:
        test = resolve_views(test_tokens, names, "--test-views")
        bad = [i for i in test if not 0 <= i < num]
        if bad:
            raise SparsePoseInputError(
                f"--test-views asks for view(s) {bad}, but the scene has {num} images (indices 0..{num - 1}).",
                "Use indices into the scene's image list sorted by file name, or file names.",
            )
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
