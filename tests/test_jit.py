"""twin.jit.compiled: cached on disk where numba can, compiled in memory where it cannot."""

import numpy as np

from twin.jit import compiled


def test_a_function_numba_cannot_cache_still_compiles():
    # a function whose source file does not exist has no cache locator: njit(cache=True) raises
    # "cannot cache function", as it does for a read-only install and home
    ns: dict = {}
    exec(compile("def twice(a):\n    return a * 2.0\n", "<no such file>", "exec"), ns)
    fn = compiled(ns["twice"])
    assert np.array_equal(fn(np.arange(3.0)), [0.0, 2.0, 4.0])
    assert type(fn._cache).__name__ == "NullCache" and fn.targetoptions.get("nogil")


def test_module_functions_are_cached():
    from twin.planning.kernels import roof_heights

    assert roof_heights._cache.__class__.__name__ == "FunctionCache"
