"""numpy's C entry points of the hot path, without their Python dispatch wrappers.

``np.count_nonzero`` and ``np.where`` are Python functions that dispatch (``__array_function__``)
before they call the C function; on the arrays of a small team the wrapper costs more than the
call: ``np.count_nonzero`` of 21 booleans takes about 0.36 us, the C function 0.10 us (this
machine, numpy 2.4). The step's code takes them from here, the same functions with the same
results. ``swarm_agent.bench.numpy_calls`` swaps them for the wrapped ones while it counts, so
that its probe still sees every call.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["count_nonzero", "where"]


def _c_function(fn: Any) -> Any:
    """The C function behind a dispatching numpy function (itself where numpy has none)."""
    impl = getattr(fn, "_implementation", fn)
    if fn is np.count_nonzero:  # its _implementation is still Python (the axis handling)
        try:
            from numpy._core.multiarray import count_nonzero as c_count
        except ImportError:  # pragma: no cover - numpy < 2
            return impl
        return c_count
    return impl


#: ``np.count_nonzero(a)`` of a whole array (no ``axis``): the number of true entries.
count_nonzero: Any = _c_function(np.count_nonzero)
#: ``np.where(c, a, b)`` (three arguments).
where: Any = _c_function(np.where)
