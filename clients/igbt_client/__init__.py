"""Python client for the igbt re-identification service (imports only httpx and pydantic).

    from igbt_client import Client
    with Client() as client:                       # IGBT_URL, IGBT_API_KEY from the environment
        ack = client.measurements.add("AV1", [{"t": 3.0, "output": "c_X", "value": 3.6}])
        estimate = client.estimate.wait(ack.revision, timeout=120)

See ``docs/client.md``. ``igbt_client.replay`` streams a dataset directory in accelerated time.
"""

from ._client import AsyncClient as AsyncClient
from ._client import Client as Client
from ._exceptions import APIConnectionError as APIConnectionError
from ._exceptions import APIResponseValidationError as APIResponseValidationError
from ._exceptions import APIStatusError as APIStatusError
from ._exceptions import APITimeoutError as APITimeoutError
from ._exceptions import AuthenticationError as AuthenticationError
from ._exceptions import BadRequestError as BadRequestError
from ._exceptions import ConflictError as ConflictError
from ._exceptions import IgbtError as IgbtError
from ._exceptions import InternalServerError as InternalServerError
from ._exceptions import NotFoundError as NotFoundError
from ._exceptions import PayloadTooLargeError as PayloadTooLargeError
from ._exceptions import PermissionDeniedError as PermissionDeniedError
from ._exceptions import RateLimitError as RateLimitError
from ._exceptions import UnprocessableEntityError as UnprocessableEntityError
from ._exceptions import ValidationError as ValidationError
from ._exceptions import WaitTimeoutError as WaitTimeoutError
from ._models import ApiKey as ApiKey
from ._models import Design as Design
from ._models import DesignList as DesignList
from ._models import Diagnostics as Diagnostics
from ._models import Estimate as Estimate
from ._models import Experiment as Experiment
from ._models import ExperimentList as ExperimentList
from ._models import InputHistory as InputHistory
from ._models import InputsVersion as InputsVersion
from ._models import Job as Job
from ._models import Measurement as Measurement
from ._models import MeasurementAck as MeasurementAck
from ._models import MeasurementChange as MeasurementChange
from ._models import MeasurementList as MeasurementList
from ._models import MeasurementRecord as MeasurementRecord
from ._models import Model as Model
from ._models import ModelVersion as ModelVersion
from ._models import ModelVersionList as ModelVersionList
from ._models import ParameterEstimate as ParameterEstimate
from ._models import Prediction as Prediction
from ._models import Study as Study
from ._models import VersionError as VersionError
from ._retry import RetryPolicy as RetryPolicy
from ._version import __version__ as __version__

__all__ = [
    "APIConnectionError",
    "APIResponseValidationError",
    "APIStatusError",
    "APITimeoutError",
    "ApiKey",
    "AsyncClient",
    "AuthenticationError",
    "BadRequestError",
    "Client",
    "ConflictError",
    "Design",
    "DesignList",
    "Diagnostics",
    "Estimate",
    "Experiment",
    "ExperimentList",
    "IgbtError",
    "InputHistory",
    "InputsVersion",
    "InternalServerError",
    "Job",
    "Measurement",
    "MeasurementAck",
    "MeasurementChange",
    "MeasurementList",
    "MeasurementRecord",
    "Model",
    "ModelVersion",
    "ModelVersionList",
    "NotFoundError",
    "ParameterEstimate",
    "PayloadTooLargeError",
    "PermissionDeniedError",
    "Prediction",
    "RateLimitError",
    "RetryPolicy",
    "Study",
    "UnprocessableEntityError",
    "ValidationError",
    "VersionError",
    "WaitTimeoutError",
    "__version__",
]

# Show the public path in reprs and tracebacks (``igbt_client.NotFoundError``), as httpx does.
for _name in __all__:
    if not _name.startswith("__"):
        globals()[_name].__module__ = "igbt_client"
del _name
