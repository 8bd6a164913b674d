"""What every spec section shares: strict models, and numbers written as text."""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
)


def int_from_text(value: Any) -> Any:
    """Accept ``1e6`` and ``1_000_000`` for integer fields: PyYAML reads ``1e6`` as a string.
    Refuse ``true``/``false``, which Python would count as 1 and 0."""
    if isinstance(value, bool):
        raise ValueError(f"expected a whole number, got {str(value).lower()}")
    if isinstance(value, str):
        text = value.strip().replace("_", "")
        try:
            number = float(text)
        except ValueError:
            return value
        if math.isfinite(number) and number.is_integer():
            return int(number)
    return value


def float_from_text(value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError(f"expected a number, got {str(value).lower()}")
    if isinstance(value, str):
        try:
            return float(value.strip().replace("_", ""))
        except ValueError:
            return value
    return value


Int = Annotated[int, BeforeValidator(int_from_text)]
Float = Annotated[float, BeforeValidator(float_from_text)]
PosInt = Annotated[int, BeforeValidator(int_from_text), Field(ge=1)]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True)
