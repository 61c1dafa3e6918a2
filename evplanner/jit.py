"""`numba.njit` on first call: a kernel module then imports without numba (about 0.2 s).

The parameter Structs that every process reads (the event camera's, the depth sensor's) live
beside their kernels, and the config imports them, so every `evplanner` command, each readiness
probe among them, would otherwise load numba to parse its options. A kernel compiled this way is
called from Python only; one kernel calling another in nopython code needs `numba.njit` itself.
"""

from __future__ import annotations

import functools
import threading

_COMPILING = threading.Lock()


def njit(**options):
    """`numba.njit(**options)`, applied when the function is first called (numba compiles, or
    loads from its cache, at a kernel's first call either way; this defers importing numba too)."""

    def wrap(fn):
        @functools.wraps(fn)
        def call(*args):
            if call.dispatcher is None:
                with _COMPILING:  # two threads' first calls make one dispatcher
                    if call.dispatcher is None:
                        import numba

                        call.dispatcher = numba.njit(**options)(fn)
            return call.dispatcher(*args)

        call.dispatcher = None
        """The numba dispatcher once called (its `signatures` are the overloads it has loaded)."""
        return call

    return wrap
