"""The PyFu graph: static validation, the fusion modules, and assembly from plugins."""

from .assemble import assemble, build_model
from .modules import FusionModule, FusionNetwork, PyFuModel, PyFuOutput, PyramidFusionBackbone
from .validate import GraphPlan, validate_recipe

__all__ = ["FusionModule", "FusionNetwork", "GraphPlan", "PyFuModel", "PyFuOutput", "PyramidFusionBackbone",
           "assemble", "build_model", "validate_recipe"]
