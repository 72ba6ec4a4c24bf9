"""Resources as nouns with verbs: ``client.experiments.create(...)``, ``client.estimate.wait(...)``."""

from .design import AsyncDesignResource, DesignResource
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
    "AsyncDesignResource", "AsyncDiagnosticsResource", "AsyncEstimateResource", "AsyncExperiments", "AsyncKeysResource",
    "AsyncMeasurements", "AsyncModelResource", "AsyncStudyResource", "DesignResource", "DiagnosticsResource",
    "EstimateResource",
    "Experiments", "KeysResource", "Measurements", "ModelResource", "StudyResource",
]
