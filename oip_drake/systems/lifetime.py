"""Working around pydrake reference cycles that Python's garbage collector cannot free.

pydrake (through at least 1.51) keeps a Python LeafSystem alive in two ways the collector
cannot see (drake issues #22515, #23930, #24162):

- a bound method registered as a port or event callback is stored in C++ and holds its system;
- each port object and its system hold each other through ``_pydrake_internal_ref_cycle_peers``,
  and the port's side of that cycle is invisible to the collector.

So every diagram of Python systems would stay in memory for good (about 5 MB per simulated
scenario here). Our systems register callbacks through :func:`weak_method`, and the builders'
one-shot runs (:func:`oip_drake.diagrams.simulate`, the replay) call :func:`release` on their
diagram when done. tests/test_memory.py checks the effect.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable

from pydrake.systems.framework import Diagram


def weak_method(method: Callable) -> Callable:
    """A function that calls the bound ``method`` while its object lives, holding it weakly."""
    reference = weakref.WeakMethod(method)
    name = getattr(method, "__qualname__", repr(method))

    def call(*args):
        bound = reference()
        if bound is None:
            raise RuntimeError(f"{name}: its system no longer exists (was its diagram released?)")
        return bound(*args)

    return call


def release(diagram) -> None:
    """Breaks the port reference cycles of ``diagram`` and of all the systems inside it (nested
    diagrams included) so that they can be freed. Call it only when nothing uses the diagram,
    its systems or their ports any more."""
    pending = [diagram]
    while pending:
        system = pending.pop()
        peers = getattr(system, "_pydrake_internal_ref_cycle_peers", None)
        if peers is not None:
            peers.clear()
        if isinstance(system, Diagram):
            pending.extend(system.GetSystems())
