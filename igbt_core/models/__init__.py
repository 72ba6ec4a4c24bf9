"""Models as data: specs, safe expression parsing and built-in models (code generation: ``igbt_core.simulate``)."""

from igbt_core.models.builtin import BUILTIN_MODELS as BUILTIN_MODELS
from igbt_core.models.builtin import fedbatch as fedbatch
from igbt_core.models.builtin import fedbatch_haldane as fedbatch_haldane
from igbt_core.models.builtin import get_builtin as get_builtin
from igbt_core.models.expr import ExpressionError as ExpressionError
from igbt_core.models.expr import parse_expression as parse_expression
from igbt_core.models.spec import ModelSpec as ModelSpec
from igbt_core.models.spec import Parameter as Parameter
from igbt_core.models.spec import SpecError as SpecError
from igbt_core.models.spec import State as State
from igbt_core.models.symbolic import SymbolicSystem as SymbolicSystem

__all__ = [
    "BUILTIN_MODELS",
    "ExpressionError",
    "ModelSpec",
    "Parameter",
    "SpecError",
    "State",
    "SymbolicSystem",
    "fedbatch",
    "fedbatch_haldane",
    "get_builtin",
    "parse_expression",
]
