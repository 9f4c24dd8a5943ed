"""numba njit with on-disk caching; NUMBA_DISABLE_JIT=1 runs the same functions as plain Python (slow, for debugging)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

if TYPE_CHECKING:
    def njit(f: F) -> F:
        """To the type checker a compiled function keeps its Python signature (numba has no types of its own)."""
        ...
else:
    njit = numba.njit(cache=True, fastmath=False, nogil=True)

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    # The arrays the compiled kernels take and return (any shape).
    F64 = npt.NDArray[np.float64]
    I64 = npt.NDArray[np.int64]
    Bool = npt.NDArray[np.bool_]
