"""Resources as nouns with verbs: ``client.experiments.create(...)``, ``client.estimate.wait(...)``."""

from .estimate import AsyncEstimateResource, EstimateResource
from .experiments import AsyncExperiments, Experiments
from .measurements import AsyncMeasurements, Measurements
from .model import AsyncModelResource, ModelResource
from .study import (
    AsyncDiagnosticsResource,
    AsyncKeysResource,
    AsyncStudyResource,
    DiagnosticsResource,
    KeysResource,
    StudyResource,
)

__all__ = [
    "AsyncDiagnosticsResource", "AsyncEstimateResource", "AsyncExperiments", "AsyncKeysResource",
    "AsyncMeasurements", "AsyncModelResource", "AsyncStudyResource", "DiagnosticsResource", "EstimateResource",
    "Experiments", "KeysResource", "Measurements", "ModelResource", "StudyResource",
]
