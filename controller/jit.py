"""Compiled kernels: one implementation in plain Python over numpy arrays, compiled by numba.

A kernel is written as scalar loops over the arrays it is given and writes its results into
buffers it is given (allocation and tiny numpy calls, not arithmetic, are what a tick costs;
DESIGN.md). ``@kernel`` compiles it on first use and keeps the machine code in numba's on-disk
cache (``__pycache__`` beside the module, or ``NUMBA_CACHE_DIR``), so only the first run on a
machine pays for the compilation. ``NUMBA_DISABLE_JIT=1`` runs the very same source as plain
Python: the kernels' tests run both ways, against Pinocchio and the numpy code as oracles.

``warm_up()`` compiles (or loads) every registered kernel by calling each module's warm-up
function once: the loop's process does it before it enables the loop, so that no first tick
waits for a compiler and trips a watchdog.
"""

from __future__ import annotations

import importlib
import os
import time

import numba
import numpy as np

DISABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")
_WARM: dict = {}  # module name -> its warm-up function
_WARMED: set = set()  # modules warmed (or being warmed) in this process

# The modules that hold kernels, imported by ``warm_up`` (a process may not have imported them yet).
KERNEL_MODULES = ("controller.frames", "controller.ik", "controller.gravity", "controller.joint_control", "controller.swivel",
                  "controller.estimate", "controller.emg.activation", "controller.admittance.modes", "controller.emg.hill",
                  "controller.emg.paths", "controller.emg.mode", "controller.mirror", "controller.mirror_mode")


KERNELS: list = []  # every compiled kernel (their dispatchers), for the no-compile-after-warm-up test


def kernel(fn):
    """Compile ``fn`` with numba (nopython, cached on disk; the GIL released while it runs)."""
    k = numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    KERNELS.append(k)
    return k


# Reassociation and fused multiply-adds allowed, NaN and infinity semantics kept: for the plant
# simulation's kernels (the mock), whose results may change in the last bits but never in meaning.
FAST = {"contract", "reassoc", "nsz", "arcp"}


def kernel_fast(fn):
    """``kernel`` with the ``FAST`` floating-point flags (the mock's physics)."""
    k = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=FAST)(fn)
    KERNELS.append(k)
    return k


def inline(fn):
    """Compile a small helper that compiled kernels call (``controller.vec3``); not a kernel of
    its own: called from Python it runs compiled too, and its specialisations follow its callers."""
    return fn if DISABLED else numba.njit(cache=True, nogil=True)(fn)


def buffer(x, dtype=np.float64) -> np.ndarray:
    """A writable, C-contiguous copy of ``x`` for a kernel's constant: numba compiles a separate
    specialisation for read-only arrays (the model's are), so a kernel warmed up on one kind and
    called with the other would compile in the middle of a tick."""
    return np.array(x, dtype=dtype, order="C", copy=True)


def warms(fn):
    """Register a module's warm-up function: it calls the module's kernels once, on small inputs."""
    _WARM[fn.__module__] = fn
    return fn


def warm_up(extra_modules: tuple = ()) -> dict:
    """Compile or load every kernel of ``KERNEL_MODULES`` and ``extra_modules`` (once per
    process); returns the seconds each module took this time (seconds of compiling on a cold
    cache, milliseconds on a warm one)."""
    for name in KERNEL_MODULES + tuple(extra_modules):
        importlib.import_module(name)
    took = {}
    for name, fn in list(_WARM.items()):
        if name in _WARMED:
            continue
        _WARMED.add(name)
        t0 = time.perf_counter()
        fn()
        took[name] = round(time.perf_counter() - t0, 3)
    return took
