"""Head ``pyramid_fusion``: the Pyramid Fusion Head (semantic aggregation, then late fusion)."""

from __future__ import annotations

from pyfu_registry.hookspecs import hookimpl

from .lidar_semantic import LidarSemanticHead, SemanticHeadParams


class PyramidFusionHeadParams(SemanticHeadParams):
    late_fusion: bool = True


class PyramidFusionHead(LidarSemanticHead):
    """The semantic aggregation of ``lidar_semantic``; with ``late_fusion`` the core appends the
    two late-fusion modules (camera decoder features, then lidar decoder features)."""

    name = "pyramid_fusion"
    summary = "Pyramid Fusion Head: semantic aggregation of the PFB outputs + optional late fusion"
    Params = PyramidFusionHeadParams

    def wants_late_fusion(self, params: PyramidFusionHeadParams) -> bool:  # type: ignore[override]
        return params.late_fusion


@hookimpl
def pyfu_plugins() -> list[type]:
    return [PyramidFusionHead]
