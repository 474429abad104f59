"""The plugin kinds' names, in pipeline order (no torch import: ``pyfu --help`` and the
argument parser's choices use them)."""

#: The kinds that build a part of the model (the conformance kit's tensor checks apply to these).
MODEL_KINDS = ("lidar_backbone", "camera_backbone", "fusion_block", "head")
KINDS = (*MODEL_KINDS, "logger")

#: The variable naming plugins to disable (also ``--disable-plugin``).
DISABLE_ENV = "PYFU_DISABLE_PLUGINS"
