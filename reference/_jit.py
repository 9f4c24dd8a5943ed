"""numba njit with on-disk caching; NUMBA_DISABLE_JIT=1 runs the same functions as plain Python (slow, for debugging)."""

from __future__ import annotations

import numba

njit = numba.njit(cache=True, fastmath=False, nogil=True)
