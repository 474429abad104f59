"""pyfu_registry: plugin registry, recipes, static validation, assembly and training of
Pyramid Fusion Networks for camera+lidar 3D semantic segmentation."""

from .graph import GraphPlan, PyFuModel, PyFuOutput, build_model, validate_recipe
from .interfaces import (PLUGIN_API_VERSION, BackboneFeatures, CameraBackbone, FusionBlock, Head, LidarBackbone,
                         PluginParams)
from .recipe import Recipe, load_recipe
from .registry import get_registry

__version__ = "0.1.0"

__all__ = ["PLUGIN_API_VERSION", "BackboneFeatures", "CameraBackbone", "FusionBlock", "GraphPlan", "Head",
           "LidarBackbone", "PluginParams", "PyFuModel", "PyFuOutput", "Recipe", "build_model", "get_registry",
           "load_recipe", "validate_recipe"]
