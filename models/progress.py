"""Progress and cancellation: one callback ``(stage, step, total)`` passed from the worker down to the
samplers; returning ``False`` cancels the job at the next check."""

from __future__ import annotations

from collections.abc import Callable

from wavediff.models.errors import Canceled

ProgressFn = Callable[[str, int, int], "bool | None"]


def check_progress(progress: ProgressFn | None, stage: str, step: int, total: int) -> None:
    """Report progress; a callback returning ``False`` cancels (raises :class:`Canceled`)."""
    if progress is not None and progress(stage, step, total) is False:
        raise Canceled(f"canceled during {stage}")
