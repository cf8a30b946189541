"""The models a deployment knows, the one a job runs on when it names none, and which have a live worker.

A model is known once a worker has announced its card (``{ns}:models``, kept when the worker goes, so a
model stays listed with ``workers: 0``) or because the API was started with it (``serve --model``,
``--default-model``): a job for a known model is accepted even while no worker serves it, and waits.

The default model of a job that names none is, in order: the configured ``default_model``; the only
known model; the bundled default (``chair``) when it is known or nothing is known yet. With several known
models and none of those, a job must name its model (``model_required``): guessing would put it on the
wrong model's queue.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from wavediff.client.contract import ModelCard, ModelInfo, ModelList
from wavediff.client.errors import ModelNotFound, ModelRequired
from wavediff.server.settings import ServerSettings
from wavediff.server.store import AsyncJobStore
from wavediff.worker.protocol import DEFAULT_MODEL


@dataclass
class Catalog:
    cards: dict[str, ModelCard]  # announced by workers
    configured: tuple[str, ...] = ()  # the API's own list (serve --model)
    configured_default: str | None = None
    workers: list[dict[str, Any]] = field(default_factory=list)  # live workers (when loaded with them)

    @classmethod
    async def load(cls, store: AsyncJobStore, settings: ServerSettings, workers: bool = True) -> Catalog:
        """The catalog now; ``workers=False`` skips the live-worker read (enough to resolve a model)."""
        live = await store.live_workers() if workers else []
        return cls(await store.model_cards(), tuple(settings.models), settings.default_model, live)

    @property
    def known(self) -> set[str]:
        names = set(self.cards) | set(self.configured)
        return names | {self.configured_default} if self.configured_default else names

    def default(self) -> str | None:
        """The model of a job that names none; None when several are known and none is the default."""
        if self.configured_default:
            return self.configured_default
        known = self.known
        if len(known) == 1:
            return next(iter(known))
        return DEFAULT_MODEL if not known or DEFAULT_MODEL in known else None

    def resolve(self, requested: str | None) -> str:
        """The model a job runs on; ModelNotFound (404) for an unknown name, ModelRequired (422) when the
        job names none and there is no default."""
        default = self.default()
        if requested is None:
            if default is None:
                raise ModelRequired(f"this deployment serves several models ({', '.join(sorted(self.known))}) "
                                    "and has no default: name one with 'model'")
            return default
        if requested in self.known or requested == default:
            return requested
        known = ", ".join(sorted(self.known | ({default} if default else set()))) or "none"
        raise ModelNotFound(f"no model {requested!r} in this deployment (known: {known}); see GET /v1/models")

    def ready_workers(self) -> Counter[str]:
        """Live workers with their model loaded, per model."""
        return Counter(str(w.get("model")) for w in self.workers if w.get("state") == "ready")

    def listing(self) -> ModelList:
        """``GET /v1/models``: every announced model with its card, live workers and their devices."""
        ready, default = self.ready_workers(), self.default()
        infos = []
        for name, card in sorted(self.cards.items()):
            devices = sorted({str(w["device"]) for w in self.workers
                              if w.get("model") == name and w.get("state") == "ready" and w.get("device")})
            infos.append(ModelInfo(**card.model_dump(), workers=ready[name], devices=devices,
                                   default=name == default))
        return ModelList(models=infos, default=default)
