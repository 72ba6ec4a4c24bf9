"""The core's errors for bad input: each names the fault in ``.field`` (a dotted path such as
``rates.r_X`` or ``experiments[1].inputs.u_S[0]``) and says what is wrong in ``.message``.

IgbtError(ValueError)        .field .message        any bad input to the core
├── SpecError                .token                 a model spec (``igbt_core.models.spec``)
├── ExpressionError          .token                 an expression string (``igbt_core.models.expr``)
├── ExperimentError                                 an experiment (``igbt_core.simulate.experiment``,
│                                                   ``igbt_core.study.dataset.experiment_from_body``)
├── ConfigError                                     a study config (``igbt_core.estimation.config``)
├── DatasetError                                    a dataset directory (``igbt_core.study.dataset``)
├── PredictionInputError                            parameter values or covariance of a prediction
│                                                   (defined in ``igbt_core.estimation.online``)
└── DesignError                                     a design request (``igbt_core.design.errors``)

Callers read the attributes; nobody takes ``str(exc)`` apart. ``str(exc)`` is
``"<field>: <message>"`` (or the message alone when the fault is the whole input) for people.
Every class is a ``ValueError``, so ``except ValueError`` still catches them. The service maps
the whole tree to HTTP 422 in one place (``service.errors``).

This module imports nothing from the rest of ``igbt_core`` (it sits below every layer).
"""

from __future__ import annotations

__all__ = ["ConfigError", "DatasetError", "ExperimentError", "ExpressionError", "IgbtError", "SpecError"]


class IgbtError(ValueError):
    """Bad input to the core; ``field`` names the fault ("" for the input as a whole)."""

    def __init__(self, message: str, *, field: str = "") -> None:
        self.message = message
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)

    def __reduce__(self) -> tuple[object, ...]:  # keyword-only arguments survive pickling (process pools)
        return _rebuild, (type(self), self.message, dict(self.__dict__))

    def with_field(self, field: str) -> IgbtError:
        """The same error (class and attributes) at another ``field``, e.g. under a prefix."""
        state = dict(self.__dict__, field=field)
        return _rebuild(type(self), self.message, state)


def _rebuild(cls: type[IgbtError], message: str, state: dict[str, object]) -> IgbtError:
    exc = cls.__new__(cls)
    field = str(state.get("field", ""))
    ValueError.__init__(exc, f"{field}: {message}" if field else message)
    exc.__dict__.update(state)
    exc.message, exc.field = message, field
    return exc


class SpecError(IgbtError):
    """A model spec is invalid; ``field`` is the dotted path to the fault (e.g. ``rates.r_X``),
    ``token`` the offending name or text if there is one."""

    def __init__(self, message: str, *, field: str, token: str = "") -> None:
        self.token = token
        super().__init__(message, field=field)


class ExpressionError(IgbtError):
    """An expression string was rejected; ``field`` says where, ``token`` what."""

    def __init__(self, message: str, *, field: str = "", token: str = "") -> None:
        self.token = token
        super().__init__(message, field=field)


class ExperimentError(IgbtError):
    """An experiment is invalid; ``field`` names the fault (e.g. ``inputs.u_S[2]``)."""

    def __init__(self, message: str, *, field: str) -> None:
        super().__init__(message, field=field)


class ConfigError(IgbtError):
    """A study config is invalid; ``field`` names the setting (``n_sim``, ``noise``, ``m_id``, …)."""

    def __init__(self, message: str, *, field: str) -> None:
        super().__init__(message, field=field)


class DatasetError(IgbtError):
    """A dataset directory is unreadable; ``field`` names the file and place
    (``experiments.json``, ``measurements.csv line 4``)."""

    def __init__(self, message: str, *, field: str) -> None:
        super().__init__(message, field=field)
