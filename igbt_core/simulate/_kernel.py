"""First-class kernel handles with the wrapper address resolved once.

numba looks the compiled address of a dispatcher up on every call that passes it as a
first-class function (≈ 0.1 ms per kernel); wrapping it in a ``WrapperAddressProtocol`` object
that remembers the address removes that from every simulation call.
"""

from __future__ import annotations

from typing import Any

from numba.core.typing import Signature
from numba.experimental.function_type import WrapperAddressProtocol, _get_wrapper_address

__all__ = ["Kernel"]


class Kernel(WrapperAddressProtocol):  # type: ignore[misc]
    """A compiled kernel (dispatcher) with a fixed signature and its cached address."""

    def __init__(self, dispatcher: Any, signature: Signature) -> None:
        self._dispatcher = dispatcher  # keeps the compiled code alive
        self._signature = signature
        self._address = int(_get_wrapper_address(dispatcher, signature))

    def __wrapper_address__(self) -> int:
        return self._address

    def signature(self) -> Signature:
        return self._signature

    def __call__(self, *args: Any) -> Any:  # calling from Python (tests, debugging)
        return self._dispatcher(*args)
