"""schemathesis hooks (``SCHEMATHESIS_HOOKS=tests/schemathesis/hooks.py``): realistic data where the schema
cannot say it. JSON Schema has no relations between two values, and the API has two, stated in the field
descriptions: a region box needs ``min < max`` on every axis, and a region job's ``delta_t`` must be smaller
than its ``steps`` (unless ``mode`` is ``direct``). Generated cases are mapped onto those rules (corners
ordered, ``delta_t`` below ``steps``) rather than sent as valid while breaking them; filtering them out
instead leaves too few cases (hypothesis's filter_too_much). Everything else is sent as generated."""

from __future__ import annotations

from typing import Any

import schemathesis
from hypothesis.internal import lambda_sources


def _describe_lambda_safely(describe: Any) -> Any:
    """hypothesis describes lambdas by parsing their source with ``ast.parse``, also while it builds a
    recursive strategy's repr. On CPython 3.11.7 that parse can raise ``SystemError: AST constructor
    recursion depth mismatch`` (a bug in ast's recursion-depth tracking, fixed in 3.11.8), which
    schemathesis reports as a runtime error of the run (1 of 2 runs on 2026-12-22). The description only
    feeds reprs, so a failed parse gets a placeholder instead."""
    def describe_or_placeholder(f: Any) -> str:
        try:
            return describe(f)
        except SystemError:
            return "lambda: <unknown>"

    return describe_or_placeholder


lambda_sources.lambda_description = _describe_lambda_safely(lambda_sources.lambda_description)


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _order_boxes(value: Any) -> Any:
    """Every ``{"min": [x, y, z], "max": [x, y, z]}`` of numbers with its corners ordered per axis (an axis
    with min == max is widened inside [-1, 1])."""
    if isinstance(value, list):
        return [_order_boxes(v) for v in value]
    if not isinstance(value, dict):
        return value
    out = {k: _order_boxes(v) for k, v in value.items()}
    lo, hi = out.get("min"), out.get("max")
    if isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi) == 3 and all(map(_number, lo + hi)):
        pairs = [sorted((a, b)) for a, b in zip(lo, hi, strict=True)]
        pairs = [(a, b) if a < b else ((a - 0.1, a) if a > -0.9 else (a, a + 0.1)) for a, b in pairs]
        out["min"], out["max"] = [p[0] for p in pairs], [p[1] for p in pairs]
    return out


@schemathesis.hook
def map_case(context: Any, case: Any) -> Any:
    """Every phase's cases (the coverage phase's boundary values too, where ``min == max``)."""
    body = case.body
    if isinstance(body, dict):
        body = _order_boxes(body)
        steps, delta_t = body.get("steps"), body.get("delta_t", 10)
        if body.get("mode") != "direct" and _number(steps) and _number(delta_t) and delta_t >= steps:
            body["steps"] = min(1000, int(delta_t) + 1)
        case.body = body
    return case
