"""Models as data: specs, safe expression parsing, built-in models and kernel code generation."""

from .builtin import BUILTIN_MODELS as BUILTIN_MODELS
from .builtin import fedbatch as fedbatch
from .builtin import fedbatch_haldane as fedbatch_haldane
from .builtin import get_builtin as get_builtin
from .codegen import CompiledModel as CompiledModel
from .codegen import compile_system as compile_system
from .expr import ExpressionError as ExpressionError
from .expr import parse_expression as parse_expression
from .spec import ModelSpec as ModelSpec
from .spec import Parameter as Parameter
from .spec import SpecError as SpecError
from .spec import State as State
from .symbolic import SymbolicSystem as SymbolicSystem

__all__ = [
    "BUILTIN_MODELS",
    "CompiledModel",
    "ExpressionError",
    "ModelSpec",
    "Parameter",
    "SpecError",
    "State",
    "SymbolicSystem",
    "compile_system",
    "fedbatch",
    "fedbatch_haldane",
    "get_builtin",
    "parse_expression",
]
