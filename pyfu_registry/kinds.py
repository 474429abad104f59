"""The four plugin kinds' names, in pipeline order (no torch import: ``pyfu --help`` and the
argument parser's choices use them)."""

KINDS = ("lidar_backbone", "camera_backbone", "fusion_block", "head")

#: The variable naming plugins to disable (also ``--disable-plugin``).
DISABLE_ENV = "PYFU_DISABLE_PLUGINS"
