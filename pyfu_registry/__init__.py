"""pyfu_registry: plugin registry, recipes, validation and training for Pyramid Fusion Networks."""
