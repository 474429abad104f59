"""Base of every recipe section: unknown keys are an error and numbers are finite."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """Base of recipe sections: unknown keys are an error, ``inf`` / ``nan`` are refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
