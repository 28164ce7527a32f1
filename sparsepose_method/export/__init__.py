"""``sparsepose-export``: a run's or a prior's cameras and point clouds, for other tools.

- :mod:`.cameras`: cameras as a COLMAP text model and a nerfstudio ``transforms.json``.
- :mod:`.pointcloud`: the trained model's point cloud (rendered expected depth, back-projected,
  cleaned with open3d) and the prior's fused cloud, as PLY.
- :mod:`.run`: what a run holds (cameras, images, the normalization of ``dataparser_transforms.json``).
- :mod:`.cli`: the command line.

Kept import-light: nerfstudio and torch are imported inside the functions that need a run.
"""
