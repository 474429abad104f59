"""``pyfu study``: a table of recipe variants trained over seeds, stages shared between rows."""

from .schema import CAMERA_CLASSES, Study, StudyError, Variant, load_study, parse_seeds

__all__ = ["CAMERA_CLASSES", "Study", "StudyError", "Variant", "load_study", "parse_seeds"]
