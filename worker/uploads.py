"""An uploaded mesh as the model reads it: its volume in the up the job asked for, or in the one it explains
best (``up='auto'``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from wavediff.models.inference.pipeline import Pipeline
    from wavediff.models.representation.upload import MeshVolume


def upload_volume(pipe: Pipeline, mesh_volume: Callable[..., MeshVolume], data: bytes, file_type: str | None,
                  up: str, timeout_s: float | None = None) -> tuple[MeshVolume, dict[str, Any]]:
    """An uploaded mesh's volume read with ``up``; ``auto`` reads it +y, then turns it to the up the model
    explains best (``models.inference.orientation``) and reports that choice and each up's score."""
    p = pipe.preset
    if up != "auto":
        return mesh_volume(data, file_type, p.resolution, p.clip, timeout_s=timeout_s, interior=p.upload_interior,
                           up=up), {"up": up}
    from wavediff.models.inference.orientation import score_ups, turn_volume

    volume = mesh_volume(data, file_type, p.resolution, p.clip, timeout_s=timeout_s, interior=p.upload_interior)
    choice = score_ups(pipe, volume.tsdf)
    return turn_volume(volume, choice.up), {"up": choice.up, "up_scores": choice.scores}
