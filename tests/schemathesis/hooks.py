"""schemathesis hooks (``SCHEMATHESIS_HOOKS=tests/schemathesis/hooks.py``): realistic data where the schema
cannot say it. JSON Schema has no relations between two values, and the API has two, stated in the field
descriptions: a region box needs ``min < max`` on every axis, and a region job's ``delta_t`` must be smaller
than its ``steps`` (unless ``mode`` is ``direct``). Generated cases that break them are dropped rather than
sent as valid; cases that break the schema itself are still sent, and must be refused."""

from __future__ import annotations

from typing import Any

import schemathesis


def _boxes_ordered(value: Any) -> bool:
    if isinstance(value, dict):
        box = value.get("min"), value.get("max")
        if all(isinstance(c, list) and len(c) == 3 for c in box) and not all(
                isinstance(a, int | float) and isinstance(b, int | float) and a < b for a, b in zip(*box, strict=True)):
            return False
        return all(_boxes_ordered(v) for v in value.values())
    if isinstance(value, list):
        return all(_boxes_ordered(v) for v in value)
    return True


def _combines(body: Any) -> bool:
    if not isinstance(body, dict) or body.get("mode") == "direct":
        return True
    delta_t, steps = body.get("delta_t", 10), body.get("steps")
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (delta_t, steps))
    return not numbers or delta_t < steps


@schemathesis.hook
def filter_case(context: Any, case: Any) -> bool:
    """Every phase's cases (the coverage phase's boundary values too, where ``min == max``)."""
    return _boxes_ordered(case.body) and _combines(case.body)
