"""numba signatures shared by the generated model kernels and the generic integrator.

Kernels are compiled with exactly these signatures and passed to the integrator as first-class
function objects (``numba.types.FunctionType``), so the integrator is compiled once for all models.
"""

from __future__ import annotations

from numba import types

vec = types.float64[::1]
mat = types.float64[:, ::1]

#: rhs(x, p, w, dx): dx = f(x, p, w)
SIG_RHS = types.void(vec, vec, vec, vec)
#: jac(x, p, w, J): J = ∂f/∂x, shape (nx, nx)
SIG_JAC = types.void(vec, vec, vec, mat)
#: jacp(x, p, w, Jp): Jp = ∂f/∂θ, shape (nx, np)
SIG_JACP = types.void(vec, vec, vec, mat)
#: djac(x, p, w, v, DJ, DJp): directional derivatives along v of ∂f/∂x and ∂f/∂θ
SIG_DJAC = types.void(vec, vec, vec, vec, mat, mat)
#: out(x, p, w, y): y = h(x, p, w)
SIG_OUT = types.void(vec, vec, vec, vec)
#: dout(x, p, w, Hx, Hp): ∂h/∂x (ny, nx) and ∂h/∂θ (ny, np)
SIG_DOUT = types.void(vec, vec, vec, mat, mat)

FT_RHS = types.FunctionType(SIG_RHS)
FT_JAC = types.FunctionType(SIG_JAC)
FT_JACP = types.FunctionType(SIG_JACP)
FT_DJAC = types.FunctionType(SIG_DJAC)
FT_OUT = types.FunctionType(SIG_OUT)
FT_DOUT = types.FunctionType(SIG_DOUT)
