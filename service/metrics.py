"""Prometheus metrics, one registry per app (so several apps can live in one process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

__all__ = ["Metrics", "CONTENT_TYPE"]

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.ingest_seconds = Histogram(
            "igbt_ingest_seconds", "Measurement ingest latency (request to durable commit)",
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5), registry=self.registry)
        self.job_seconds = Histogram(
            "igbt_job_seconds", "Re-identification job latency (claim to result)", ["outcome"],
            buckets=(0.1, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800), registry=self.registry)
        self.queue_depth = Gauge("igbt_queue_depth", "Queued re-identification jobs", registry=self.registry)
        self.http_requests = Counter("igbt_http_requests", "HTTP requests", ["method", "route", "status"],
                                     registry=self.registry)
        self.http_seconds = Histogram("igbt_http_request_seconds", "HTTP request latency", ["method", "route"],
                                      registry=self.registry)

    def render(self) -> bytes:
        return generate_latest(self.registry)
