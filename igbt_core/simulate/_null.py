"""No-op sensitivity kernels passed to the integrator in state-only runs (it never calls them)."""

from numba import njit

from igbt_core.simulate._signatures import SIG_DJAC, SIG_DOUT, SIG_JACP


@njit(SIG_JACP, cache=True, nogil=True)
def jacp(x, p, w, Jp):  # type: ignore[no-untyped-def]  # noqa: ARG001
    pass


@njit(SIG_DJAC, cache=True, nogil=True)
def djac(x, p, w, v, DJ, DJp):  # type: ignore[no-untyped-def]  # noqa: ARG001
    pass


@njit(SIG_DOUT, cache=True, nogil=True)
def dout(x, p, w, Hx, Hp):  # type: ignore[no-untyped-def]  # noqa: ARG001
    pass
