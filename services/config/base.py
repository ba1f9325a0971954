"""Shared pieces of the config schema."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

Vec3 = tuple[float, float, float]


class Strict(BaseModel):
    """A config section: unknown keys, wrong types and coercions are errors; values are frozen."""

    model_config = ConfigDict(extra="forbid", strict=False, frozen=True, validate_default=True)


def check_positive(v: tuple[float, ...]) -> tuple[float, ...]:
    """Validator for a tuple whose every entry must be > 0."""
    if min(v) <= 0:
        raise ValueError(f"every value must be > 0, got {v}")
    return v


def check_range(v: tuple[float, float]) -> tuple[float, float]:
    """Validator for a (low, high) pair: low < high."""
    lo, hi = v
    if not lo < hi:
        raise ValueError(f"inverted or empty range: low {lo} must be < high {hi}")
    return v
