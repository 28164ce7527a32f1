"""Front end: 3+ unposed photos -> :class:`~sparsepose_method.frontend.scene_prior.ScenePrior`.

Entry points (import them from their modules; this package stays import-light):

- :func:`sparsepose_method.frontend.api.estimate_prior` (``image_paths, settings, progress``): run a backend.
- :func:`sparsepose_method.frontend.api.get_or_compute_prior` (``images_dir, image_names, settings``):
  the same, cached next to the data (or under ``$XDG_CACHE_HOME/sparsepose`` for read-only data).
- :class:`sparsepose_method.frontend.settings.FrontendSettings`: every option (the cache key).
- ``sparsepose-estimate`` (:mod:`sparsepose_method.frontend.cli`).

Modules, along the data's path: ``images`` (loading, input checks, working size), ``features`` (SIFT,
pair choice by retrieval, matching, epipolar geometry), ``sfm`` (the sparse-view builder for up to 3
views, and the fallback), ``colmap_model`` (our models as pycolmap reconstructions: pycolmap's
incremental mapper from 4 views, Ceres adjustment), ``reliability`` (the verdict in ``quality``),
``object_centric`` (silhouette-based pose fallback for wide-baseline views of one object), ``dense``
(plane-sweep depth, fusion), ``assembly`` (cameras -> prior: depth ranges, normalization, near/far),
``classical`` / ``given_poses`` / ``mast3r`` (backends), ``settings`` (options), ``api``
(orchestration and cache), ``scene_prior`` (folder format), ``bounds`` (near/far). Camera types shared
with ``data/`` live in :mod:`sparsepose_method.cameras`, image decoding in
:mod:`sparsepose_method.image_files`; the front end imports nothing from ``data/``, except the given
backend, which reads posed datasets through ``data.scene_readers``.
"""
