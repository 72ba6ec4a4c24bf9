"""``Client`` and ``AsyncClient``: the resources of one study, reached with one API key."""

from __future__ import annotations

from collections.abc import AsyncIterable, AsyncIterator, Iterator, Mapping, Sequence
from dataclasses import replace
from types import TracebackType

import httpx

from ._base_client import AsyncAPIClient, SyncAPIClient, Timeout
from ._models import Estimate, Inputs, Prediction
from ._resources import (
    AsyncDesignResource,
    AsyncDiagnosticsResource,
    AsyncEstimateResource,
    AsyncExperiments,
    AsyncKeysResource,
    AsyncMeasurements,
    AsyncModelResource,
    AsyncStudyResource,
    DesignResource,
    DiagnosticsResource,
    EstimateResource,
    Experiments,
    KeysResource,
    Measurements,
    ModelResource,
    StudyResource,
)
from ._retry import RetryPolicy
from ._streaming import IdempotencyKeyFn, MeasurementSource, SourceItem

__all__ = ["AsyncClient", "Client"]


class Client(SyncAPIClient):
    """A client for one study of an igbt service.

    ``base_url`` (``IGBT_URL``, default ``http://127.0.0.1:8000``), ``api_key`` (``IGBT_API_KEY``),
    ``timeout`` (s or ``httpx.Timeout``; ``IGBT_TIMEOUT``, default 30 s), ``max_retries``
    (``IGBT_MAX_RETRIES``, default 3) or a whole ``retry=RetryPolicy(...)``. Tests inject
    ``http_client=`` or ``transport=``.
    Use it as a context manager, or call :meth:`close`.
    """

    experiments: Experiments
    measurements: Measurements
    estimate: EstimateResource
    model: ModelResource
    study: StudyResource
    keys: KeysResource
    diagnostics: DiagnosticsResource
    design: DesignResource

    def __init__(self, base_url: str | httpx.URL | None = None, api_key: str | None = None, *,
                 timeout: Timeout | None = None, max_retries: int | None = None, retry: RetryPolicy | None = None,
                 headers: Mapping[str, str] | None = None, http_client: httpx.Client | None = None,
                 transport: httpx.BaseTransport | None = None) -> None:
        super().__init__(base_url, api_key, timeout=timeout, max_retries=max_retries, retry=retry, headers=headers,
                         http_client=http_client, transport=transport)
        self.experiments = Experiments(self)
        self.measurements = Measurements(self)
        self.estimate = EstimateResource(self)
        self.model = ModelResource(self)
        self.study = StudyResource(self)
        self.keys = KeysResource(self)
        self.diagnostics = DiagnosticsResource(self)
        self.design = DesignResource(self)

    def predict(self, experiment_id: str, inputs: Inputs | None = None, *, t_end: float | None = None,
                t_grid: Sequence[float] | None = None) -> Prediction:
        """Shortcut for :meth:`Experiments.predict`."""
        return self.experiments.predict(experiment_id, inputs, t_end=t_end, t_grid=t_grid)

    def stream(self, source: MeasurementSource, *, idempotency_key: IdempotencyKeyFn | None = None,
               timeout: float = 300.0) -> Iterator[Estimate]:
        """Shortcut for :meth:`Measurements.stream`."""
        return self.measurements.stream(source, idempotency_key=idempotency_key, timeout=timeout)

    def with_options(self, *, timeout: Timeout | None = None, max_retries: int | None = None) -> Client:
        """A client sharing this one's connection pool with other timeout or retry settings."""
        retry = self.retry if max_retries is None else replace(self.retry, max_retries=max_retries)
        return Client(self.base_url, self.api_key, timeout=timeout if timeout is not None else self.timeout,
                      retry=retry, headers=self.headers, http_client=self._http)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<igbt_client.Client base_url={self.base_url!r}>"


class AsyncClient(AsyncAPIClient):
    """The async client (``async with AsyncClient() as client: await client.estimate.get()``);
    arguments as :class:`Client`. In-process tests: ``transport=httpx.ASGITransport(app=app)``."""

    experiments: AsyncExperiments
    measurements: AsyncMeasurements
    estimate: AsyncEstimateResource
    model: AsyncModelResource
    study: AsyncStudyResource
    keys: AsyncKeysResource
    diagnostics: AsyncDiagnosticsResource
    design: AsyncDesignResource

    def __init__(self, base_url: str | httpx.URL | None = None, api_key: str | None = None, *,
                 timeout: Timeout | None = None, max_retries: int | None = None, retry: RetryPolicy | None = None,
                 headers: Mapping[str, str] | None = None, http_client: httpx.AsyncClient | None = None,
                 transport: httpx.AsyncBaseTransport | None = None) -> None:
        super().__init__(base_url, api_key, timeout=timeout, max_retries=max_retries, retry=retry, headers=headers,
                         http_client=http_client, transport=transport)
        self.experiments = AsyncExperiments(self)
        self.measurements = AsyncMeasurements(self)
        self.estimate = AsyncEstimateResource(self)
        self.model = AsyncModelResource(self)
        self.study = AsyncStudyResource(self)
        self.keys = AsyncKeysResource(self)
        self.diagnostics = AsyncDiagnosticsResource(self)
        self.design = AsyncDesignResource(self)

    async def predict(self, experiment_id: str, inputs: Inputs | None = None, *, t_end: float | None = None,
                      t_grid: Sequence[float] | None = None) -> Prediction:
        return await self.experiments.predict(experiment_id, inputs, t_end=t_end, t_grid=t_grid)

    def stream(self, source: MeasurementSource | AsyncIterable[SourceItem], *,
               idempotency_key: IdempotencyKeyFn | None = None, timeout: float = 300.0) -> AsyncIterator[Estimate]:
        """Shortcut for :meth:`AsyncMeasurements.stream` (``async for estimate in client.stream(...)``)."""
        return self.measurements.stream(source, idempotency_key=idempotency_key, timeout=timeout)

    def with_options(self, *, timeout: Timeout | None = None, max_retries: int | None = None) -> AsyncClient:
        retry = self.retry if max_retries is None else replace(self.retry, max_retries=max_retries)
        return AsyncClient(self.base_url, self.api_key, timeout=timeout if timeout is not None else self.timeout,
                           retry=retry, headers=self.headers, http_client=self._http)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.close()

    def __repr__(self) -> str:
        return f"<igbt_client.AsyncClient base_url={self.base_url!r}>"
