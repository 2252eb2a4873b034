"""Programs compiled ahead of their first call, in a background thread.

XLA's CPU compiler is single-threaded, and a full-model MJX program takes about a minute to
compile on this 2-core machine.  A job that knows the types of a program's arguments before
it has their values (the PD plans it is about to solve, say) can start the compilation with
placeholders of those types and do its other work meanwhile: :func:`executable` lowers and
compiles ``jax.jit`` function ``fn`` once per argument types (pytree structure and every
leaf's shape, dtype and weak type), optionally in the one background worker, and every later
call for arguments of the same types gets the same executable.  ``jax.jit``'s own cache does
not see these executables, so a caller that compiled ahead keeps calling through here.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import jax

# executables by (function, argument types); one worker, so programs compile one at a time
# beside the caller's thread
_EXECUTABLES: dict[Any, Future] = {}
_COMPILER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="brachx-compile")


def signature(fn: Callable, args: tuple) -> tuple:
    """What an executable of ``fn`` is specific to: the pytree and every leaf's type."""
    leaves, treedef = jax.tree.flatten(args)
    return (id(fn), treedef, tuple(jax.typeof(a) for a in leaves))


def executable(fn: Callable, args: tuple, background: bool = False) -> Future:
    """The Future of ``fn`` (a ``jax.jit`` function) compiled for arguments like ``args``:
    lowered and compiled once per :func:`signature`, in the background worker when
    ``background`` (the caller goes on), else here.  Keep ``fn`` alive while it is used: its
    id keys the cache."""
    sig = signature(fn, args)
    if sig not in _EXECUTABLES:
        build = lambda: fn.lower(*args).compile()  # noqa: E731
        if background:
            _EXECUTABLES[sig] = _COMPILER.submit(build)
        else:
            done: Future = Future()
            done.set_result(build())
            _EXECUTABLES[sig] = done
    return _EXECUTABLES[sig]


def call(fn: Callable, *args):
    """``fn(*args)`` through its ahead-of-time executable (compiled here if none is)."""
    return executable(fn, args).result()(*args)
