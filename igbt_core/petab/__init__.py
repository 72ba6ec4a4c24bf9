"""PEtab v1 problems in igbt: import (SBML + tables) and PEtab's likelihood (see docs/petab.md)."""

from igbt_core.petab.fit import MultiStartResult as MultiStartResult
from igbt_core.petab.fit import multistart as multistart
from igbt_core.petab.problem import ImportedProblem as ImportedProblem
from igbt_core.petab.problem import Likelihood as Likelihood
from igbt_core.petab.problem import import_problem as import_problem
from igbt_core.petab.sbml import PetabImportError as PetabImportError

__all__ = ["ImportedProblem", "Likelihood", "MultiStartResult", "PetabImportError", "import_problem", "multistart"]
