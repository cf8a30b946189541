"""``/metrics``: a Prometheus exposition rendered from Redis-held counters and histograms.

Workers on any host write their observations to Redis (see ``worker.queue.HISTOGRAMS``); the API
renders a consistent fleet-wide view on each scrape, so one scrape target is enough.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric

from wavediff.server.store import MetricsSnapshot
from wavediff.worker.protocol import HISTOGRAMS, split_counter

_HELP = {
    "queue_wait_seconds": "Seconds from submission to start, by job type.",
    "stage_seconds": "Seconds per pipeline stage, per batch.",
    "batch_size": "Shapes sampled together per batch, by job type.",
}


class _SnapshotCollector:
    def __init__(self, snap: MetricsSnapshot) -> None:
        self.snap = snap

    def collect(self) -> Iterator[Metric]:
        jobs = CounterMetricFamily("wavediff_jobs", "Jobs by model, type and status (submitted, succeeded, "
                                   "failed, canceled).", labels=["model", "type", "status"])
        for key, value in sorted(self.snap.counters.items()):
            parts = split_counter(key)
            if parts is not None:
                job_type, status, model = parts
                jobs.add_metric([model, job_type, status], value)
        yield jobs
        depth = GaugeMetricFamily("wavediff_queue_depth", "Jobs queued, not yet running, by model.",
                                  labels=["model"])
        for model, n in sorted(self.snap.queue_depth.items()):
            depth.add_metric([model], n)
        yield depth
        in_flight = GaugeMetricFamily("wavediff_jobs_in_flight", "Jobs taken by a worker and not yet "
                                      "acknowledged, by model.", labels=["model"])
        for model, n in sorted(self.snap.in_flight.items()):
            in_flight.add_metric([model], n)
        yield in_flight
        workers = GaugeMetricFamily("wavediff_workers", "Live workers by model and state.", labels=["model", "state"])
        states: dict[tuple[str, str], int] = defaultdict(int)
        for model in self.snap.queue_depth:  # every known model, with 0 where none runs
            for state in ("loading", "ready", "stopping"):
                states[(model, state)] += 0
        for w in self.snap.workers:
            states[(str(w.get("model", "")), str(w.get("state", "unknown")))] += 1
        for (model, state), n in sorted(states.items()):
            workers.add_metric([model, state], n)
        yield workers
        yield from self._histograms()

    def _histograms(self) -> Iterator[Metric]:
        for name, (label, bounds) in HISTOGRAMS.items():
            family = HistogramMetricFamily(f"wavediff_{name}", _HELP.get(name, name), labels=[label])
            per_label: dict[str, dict[str, float]] = defaultdict(dict)
            for key, value in self.snap.hist.items():
                hname, _, rest = key.partition("|")
                if hname == name:
                    label_value, _, slot = rest.rpartition("|")
                    per_label[label_value][slot] = value
            for label_value, slots in sorted(per_label.items()):
                cumulative, buckets = 0.0, []
                for i, bound in enumerate(bounds):
                    cumulative += slots.get(str(i), 0.0)
                    buckets.append((_bound(bound), cumulative))
                buckets.append(("+Inf", slots.get("count", cumulative + slots.get(str(len(bounds)), 0.0))))
                family.add_metric([label_value], buckets, sum_value=slots.get("sum", 0.0))
            yield family


def _bound(value: float) -> str:
    return repr(float(value))


def render(snapshot: MetricsSnapshot) -> bytes:
    registry = CollectorRegistry(auto_describe=False)
    registry.register(_SnapshotCollector(snapshot))
    return generate_latest(registry)
