"""Front end: 3+ unposed photos -> :class:`~sparsepose_method.frontend.scene_prior.ScenePrior`.

Entry points (import them from their modules; this package stays import-light):

- :func:`sparsepose_method.frontend.api.estimate_prior` (``image_paths, settings, progress``): run a backend.
- :func:`sparsepose_method.frontend.api.get_or_compute_prior` (``images_dir, image_names, settings``):
  the same, cached next to the data (or under ``$XDG_CACHE_HOME/sparsepose`` for read-only data).
- :class:`sparsepose_method.frontend.api.FrontendSettings`: every option (the cache key).
- ``sparsepose-estimate`` (:mod:`sparsepose_method.frontend.cli`).

Modules: ``images`` (loading, input checks), ``features`` (SIFT, matching, epipolar geometry),
``sfm`` (sparse-view structure from motion), ``object_centric`` (silhouette-based pose fallback for
wide-baseline views of one object), ``dense`` (plane-sweep depth, fusion), ``mast3r``
(MASt3R-SfM backend), ``scene_prior`` (folder format), ``bounds`` (near/far).
"""
