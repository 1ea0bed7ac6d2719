"""numba for the compiled kernels (model/kernels.py, control/batch.py), where it can be used.

The one place that decides whether the compiled paths exist, and that keeps numba's on-disk
cache from breaking a run:

* ``numba`` is None where numba does not import, or where ``NUMBA_DISABLE_JIT`` is set (numba
  then runs the kernels as Python, and the kernels' pointer intrinsics cannot run as Python):
  the engine then runs the reference loop, the same results (``reason`` says why). numba is
  imported on first use of ``numba``/``reason``/:func:`njit`, not with this module;
* :func:`jitable` marks a law written once as a plain function, for the reference to call and
  the kernels to compile;
* :func:`njit` compiles with ``cache=True``; where numba finds no writable cache folder (a
  read-only installation and HOME, ``NUMBA_CACHE_DIR`` unset) it compiles without a cache,
  with one ``note:`` line on stderr; a cache entry that cannot be read (a corrupted or foreign
  ``.nbi``/``.nbc`` file) is recompiled, with one ``note:`` line, instead of failing the run.

Below every other layer: it imports only numba (and numpy, for math.fmod's compiled form).
"""

from __future__ import annotations

import marshal
import math
import sys


def _load():
    try:
        import numba
    except Exception as exc:  # noqa: BLE001 - any import failure: the reference loop
        return None, f"numba does not import ({type(exc).__name__})"
    try:
        disabled = bool(numba.config.DISABLE_JIT)
    except Exception:  # noqa: BLE001 - an unknown numba: trust it
        disabled = False
    if disabled:
        return None, "NUMBA_DISABLE_JIT is set"
    return numba, None


_STATE: tuple | None = None


def _state() -> tuple:
    """(numba or None, why not): numba is imported on first use (``neckreflex.control`` and the
    reference loop import this module without paying for numba's import)."""
    global _STATE
    if _STATE is None:
        _STATE = _load()
        _register_pending()
    return _STATE


def __getattr__(name: str):  # ``numba`` and ``reason``, loaded on first use
    if name == "numba":
        return _state()[0]
    if name == "reason":
        return _state()[1]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

_NOTED: set = set()

#: The options of every compiled kernel.
OPTIONS = {"nogil": True, "boundscheck": False}


def note(key: str, text: str) -> None:
    """One ``note:`` line on stderr per ``key`` and process."""
    if key in _NOTED:
        return
    _NOTED.add(key)
    try:
        print(f"note: {text}", file=sys.stderr, flush=True)
    except Exception:  # noqa: BLE001 - a closed stderr must not fail a run
        pass


def _guard(disp, depends=()) -> None:
    """Make the dispatcher's disk cache unable to fail a call: an entry that does not load is
    recompiled (and saved over, where the index is readable), a save that fails is skipped.
    ``depends``: the :func:`jitable` functions of other modules the kernel calls; their code is
    part of the cache key (numba's own key sees only the kernel's file, so an edited law in
    another file would otherwise load the stale compiled kernel)."""
    cache = getattr(disp, "_cache", None)
    load, save = getattr(cache, "load_overload", None), getattr(cache, "save_overload", None)
    if load is None or save is None:
        return
    key = getattr(cache, "_index_key", None)
    if depends and key is not None:
        import hashlib

        extra = hashlib.sha256(b"".join(marshal.dumps(f.__code__) for f in depends)).hexdigest()
        cache._index_key = lambda sig, codegen: key(sig, codegen) + (extra,)
    where = getattr(cache, "cache_path", "?")

    def load_overload(sig, target_context):
        try:
            return load(sig, target_context)
        except Exception as exc:  # noqa: BLE001 - any unreadable entry: compile instead
            note("cache-load", f"numba's cache in {where} could not be read ({type(exc).__name__}: "
                 f"{str(exc)[:80]}); compiling instead (≈ 20 s), and writing a fresh entry where it can")
            return None

    def save_overload(sig, data):
        try:
            save(sig, data)
        except Exception as exc:  # noqa: BLE001 - the compiled code works without its cache entry
            note("cache-save", f"numba's cache in {where} could not be written ({type(exc).__name__}); "
                 "the compiled kernels are not cached (each process compiles them, ≈ 20 s)")

    cache.load_overload, cache.save_overload = load_overload, save_overload


def njit(func, depends=()):
    """``numba.njit(cache=True, **OPTIONS)(func)``, with the cache fallbacks of the module doc
    (``depends``: see :func:`_guard`)."""
    numba = _state()[0]
    try:
        disp = numba.njit(cache=True, **OPTIONS)(func)
    except RuntimeError as exc:  # "cannot cache function ...: no locator available for file ..."
        if "cache" not in str(exc):
            raise
        note("no-cache", "no writable folder for numba's cache (the installation and HOME are read-only); "
             "compiling the kernels without one: each process compiles them (≈ 20 s). Set NUMBA_CACHE_DIR "
             "to a writable folder to keep them")
        return numba.njit(**OPTIONS)(func)
    _guard(disp, depends)
    return disp


_PENDING: list = []


def jitable(func):
    """A law written once, as a plain Python function: the reference calls it as it is, and
    compiled kernels that call it compile it with them (numba's ``register_jitable``, done when
    numba is first used; pass it in ``njit(..., depends=)`` when the kernel lives in another
    module). Returns ``func`` itself. ``math.fmod`` (which numba lacks) compiles as ``np.fmod``
    (LLVM's frem, a libm fmod: exact, as math.fmod is)."""
    _PENDING.append(func)
    if _STATE is not None:
        _register_pending()
    return func


def _register_pending() -> None:
    numba = _STATE[0] if _STATE is not None else None
    if numba is None or not _PENDING:
        return
    from numba.extending import overload, register_jitable

    if not getattr(_register_pending, "fmod", False):
        import numpy as np

        @overload(math.fmod)
        def _fmod(x, y):  # noqa: ARG001 - the types numba gives
            def impl(x, y):
                return np.fmod(x, y)

            return impl

        _register_pending.fmod = True
    while _PENDING:
        register_jitable(_PENDING.pop(0))


def cache_compiled(dispatchers) -> None:
    """Give third-party ``numba.jit`` functions that were compiled without ``cache=True`` the same
    on-disk cache (and the same fallbacks) as ours: numba's public ``Dispatcher.enable_caching``.

    Used for the dynamic-time-warping kernels of ``dtwalign`` (under objective-rating-metrics'
    ISO/TS 18571 magnitude rating), which otherwise compile in every process (≈ 20–35 s on the
    2-core VM for each ``neckreflex rate``/``validate``). Anything that is not a dispatcher, or
    where no cache folder can be written, is left as it was (it still works, uncached).
    """
    if _state()[0] is None:
        return
    for disp in dispatchers:
        if getattr(disp, "_cache", None) is None or not hasattr(disp, "enable_caching"):
            continue
        if type(disp._cache).__name__ != "NullCache":
            continue  # already cached (cache=True, or enabled before)
        try:
            disp.enable_caching()
        except Exception:  # noqa: BLE001 - no locator for a cache folder: stay uncached
            continue
        _guard(disp)


def compiled_entry(disp, args):
    """numba's compiled entry point of the dispatcher ``disp`` for the types of ``args``
    (``Dispatcher.overloads``), or None where there is none (not compiled for these types yet).
    Calling it skips numba's per-call type dispatch, which for a named tuple of arrays costs
    ≈ 2–3 µs a call (measured: 3.2 µs through the dispatcher, 0.95 µs through the entry, for a
    named tuple of 10 arrays)."""
    try:
        key = tuple(disp.typeof_pyval(a) for a in args)
        cres = disp.overloads.get(key)
    except Exception:  # noqa: BLE001 - not a dispatcher, or an unknown numba: dispatch as usual
        return None
    return None if cres is None else cres.entry_point


class Kernel:
    """A compiled kernel at one call site whose arguments keep their types from call to call
    (the batch engine's own arrays and named tuples, allocated once per batch): the first call
    goes through numba's dispatcher (compiling or loading the kernel), the later ones straight
    to the compiled entry point for those types (:func:`compiled_entry`). Not for call sites
    whose argument types may change: the entry point does not check them."""

    __slots__ = ("dispatcher", "entry")

    def __init__(self, dispatcher):
        self.dispatcher, self.entry = dispatcher, None

    def __call__(self, *args):
        entry = self.entry
        if entry is not None:
            return entry(*args)
        out = self.dispatcher(*args)
        self.entry = compiled_entry(self.dispatcher, args)
        return out


__all__ = ["numba", "reason", "njit", "jitable", "note", "OPTIONS", "cache_compiled", "compiled_entry", "Kernel"]
