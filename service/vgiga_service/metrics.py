"""Prometheus metrics of one server process (both transports share them).

Each server gets its own registry, so several servers in one process (tests) do not
collide and `/metrics` shows only this server's series.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

_LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5,
                    0.75, 1.0, 1.5, 2.5, 5.0, 10.0)


class ServiceMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "vgiga_requests", "Requests by route, status and the model version that answered",
            ["transport", "route", "status", "model", "version"], registry=r)
        self.stage_seconds = Histogram(
            "vgiga_stage_seconds", "Latency of each request stage (parse, queue, inference, "
            "total)", ["stage"], buckets=_LATENCY_BUCKETS, registry=r)
        self.in_flight = Gauge("vgiga_in_flight_requests", "Requests being served now",
                               registry=r)
        self.queue_depth = Gauge("vgiga_queued_requests", "Requests waiting for a worker",
                                 registry=r)
        self.batch_size = Histogram("vgiga_batch_size", "Requests per encoder pass",
                                    buckets=(1, 2, 3, 4, 6, 8, 12, 16, 32), registry=r)
        self.model_loaded = Gauge("vgiga_model_version_loaded",
                                  "1 for each model version that takes traffic",
                                  ["model", "version", "digest"], registry=r)
        self.model_rejected = Gauge("vgiga_model_version_rejected",
                                    "1 for each version on disk whose load or verify failed "
                                    "(GET /models says why)", ["model", "version"], registry=r)
        self.dropped = Counter("vgiga_dropped_requests", "Queued requests dropped before any "
                               "compute because their caller gave up (disconnect, cancel, "
                               "deadline)", ["reason"], registry=r)
        self.reloads = Counter("vgiga_model_reloads", "Version (re)loads by outcome",
                               ["model", "status"], registry=r)

    def observe_stages(self, timing_ms: dict[str, float]) -> None:
        for stage, ms in timing_ms.items():
            self.stage_seconds.labels(stage).observe(ms / 1000.0)

    def count(self, transport: str, route: str, status: str | int, model: str = "",
              version: str | int = "") -> None:
        self.requests.labels(transport, route, str(status), model, str(version)).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)
