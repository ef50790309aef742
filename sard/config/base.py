"""The strict base every config section derives from.

Unknown keys are rejected, NaN/inf are refused, defaults are validated too, and sections are
frozen so a running service cannot mutate its own config by accident.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """A config section: every field has a description, a safe default and bounds."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        frozen=True,
        validate_default=True,
        str_strip_whitespace=True,
    )
