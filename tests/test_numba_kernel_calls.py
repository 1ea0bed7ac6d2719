"""neckreflex._numba.Kernel: a hot call site past numba's per-call type dispatch, same results."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from neckreflex import _numba


class _Pair(NamedTuple):
    x: np.ndarray
    y: np.ndarray


def _dot_py(p, k):
    s = 0.0
    for i in range(p.x.size):
        s += p.x[i] * p.y[i] * k
    return s


@pytest.mark.skipif(_numba.numba is None, reason="numba not used here")
def test_kernel_takes_the_compiled_entry_after_its_first_call_with_the_same_results():
    disp = _numba.numba.njit(_dot_py)
    p = _Pair(np.arange(5.0), np.linspace(0.0, 1.0, 5))
    assert _numba.compiled_entry(disp, (p, 2.0)) is None  # not compiled for these types yet
    k = _numba.Kernel(disp)
    first = k(p, 2.0)
    assert k.entry is not None and k.entry is _numba.compiled_entry(disp, (p, 2.0))
    assert first == _dot_py(p, 2.0)
    p.x[:] = np.arange(5.0)[::-1]  # the same arrays, new numbers: the entry reads them
    assert k(p, 3.0) == disp(p, 3.0) == _dot_py(p, 3.0)


def test_compiled_entry_of_something_else_is_none():
    assert _numba.compiled_entry(len, ([1, 2],)) is None
