"""The cyclic garbage collector and the objects a process keeps for its whole life.

Importing torch and transformers and loading a policy makes some 370k objects (modules, classes,
functions, parameters) that live as long as the process. The collector walks them on its own
schedule: while they are made (about 1 s of a 4-4.6 s policy load on a CPU core, timed with
`gc.callbacks`), right after (the collections that a pause put off), in every full collection of
the run, and at exit (about 1 s more): every `thaw` command, sweep job and worker pays that. An
evaluation's process spent 1.06-2.00 s collecting in a 16-episode run, 0.02-0.06 s with its load
paused and then frozen (docs/benchmarks.md).
"""

from __future__ import annotations

import atexit
import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def no_collections(then_freeze: bool = False) -> Iterator[None]:
    """No cyclic collections inside (for code that builds long-lived objects: imports, a policy's
    load); the collector resumes as it was. Cycles made meanwhile are collected afterwards.

    `then_freeze`: every object alive at the block's end (what it built, and all before) is kept out
    of the collector's walks from then on, until `thaw()`, which returns them to its oldest
    generation; garbage among them waits for that. Frozen before the collector resumes: its next
    allocation would otherwise start a collection walking all that the block made (0.6-0.9 s after
    a policy's load, counted with `gc.callbacks`)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if then_freeze:
            gc.freeze()
        if was:
            gc.enable()


def thaw() -> None:
    """Undo `no_collections(then_freeze=True)` (and any other freeze): what it kept out of the
    collector's walks is walked again, and collected when it is garbage."""
    gc.unfreeze()


def freeze_at_exit() -> None:
    """At exit, after the main thread and the non-daemon threads are done, move every object out of
    the collector's reach: the interpreter's shutdown collections then walk none of them (0.7-1.1 s
    -> 0.1-0.3 s after torch and transformers). Objects in reference cycles are then left
    unfinalised, which Python does not promise to do at exit anyway."""
    atexit.register(gc.freeze)
