"""igbt service: a FastAPI app for online re-identification, its store, job queue and worker.

The names below are imported lazily on first use (as in ``igbt_core``), so that ``import
service.cli`` (``igbt --help``) does not pay for FastAPI, SQLAlchemy, numba and sympy.
``from service import Worker`` and ``from service import store`` (a submodule) work as before.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # for type checkers and IDEs; at run time ``__getattr__`` imports them
    from .admin import create_key as create_key
    from .admin import create_study as create_study
    from .errors import ServiceError as ServiceError
    from .main import create_app as create_app
    from .main import run_server as run_server
    from .settings import Settings as Settings
    from .worker import Worker as Worker
    from .worker import run_worker as run_worker

# name -> the module that defines it
_EXPORTS: dict[str, str] = {
    "ServiceError": "service.errors",
    "Settings": "service.settings",
    "Worker": "service.worker",
    "create_app": "service.main",
    "create_key": "service.admin",
    "create_study": "service.admin",
    "create_study_from_petab": "service.petab_import",
    "run_server": "service.main",
    "run_worker": "service.worker",
}

__all__ = ["ServiceError", "Settings", "Worker", "create_app", "create_key", "create_study", "create_study_from_petab",
           "run_server", "run_worker"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:  # AttributeError lets ``from service import store`` import the submodule
        raise AttributeError(f"module 'service' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
