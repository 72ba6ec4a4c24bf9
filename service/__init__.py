"""igbt service: a FastAPI app for online re-identification, its store, job queue and worker."""

from .admin import create_key as create_key
from .admin import create_study as create_study
from .errors import ServiceError as ServiceError
from .main import create_app as create_app
from .main import run_server as run_server
from .settings import Settings as Settings
from .worker import Worker as Worker
from .worker import run_worker as run_worker

__all__ = ["ServiceError", "Settings", "Worker", "create_app", "create_key", "create_study", "run_server", "run_worker"]
