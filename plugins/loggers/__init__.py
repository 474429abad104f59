"""Built-in training loggers: TensorBoard and MLflow (each needs its optional extra installed)."""
