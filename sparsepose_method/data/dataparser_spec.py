"""Registration of ``sparsepose-data`` with nerfstudio (kept apart from method_configs: importing it
from there creates a circular import through nerfstudio's registry)."""

from nerfstudio.plugins.registry_dataparser import DataParserSpecification

from sparsepose_method.data.dataparser import SparsePoseDataParserConfig

sparsepose_dataparser = DataParserSpecification(
    config=SparsePoseDataParserConfig(),
    description="Photos, a posed scene (LLFF, Blender, transforms.json, COLMAP, DTU, Middlebury) or a sparsepose prior.",
)
