"""Subnormal floats flushed to zero in every CPU thread torch computes in.

A classifier over thousands of reference vertices grows confident as it trains, and the
softmax of most wrong vertices falls below float32's smallest normal number (1.18e-38).
A late-epoch GCNN3 on TOSCA had a large share of its softmax entries and of the logits'
gradient subnormal. An x86 core computes with a subnormal operand or result in microcode,
many times slower, so the classifier's backward products slowed the whole step several
times over, and its epochs with it; a less confident softmax (the FAUST networks) stays
normal and gains little. ``benches/timing/denormals.py`` measures a run's step both ways
from its checkpoint; the results are in docs/training.md ("Subnormal floats flushed to
zero"). Flushing (the CPU's FTZ and DAZ modes, :func:`torch.set_flush_denormal`) changes no
value of magnitude 1.18e-38 or more.

The mode is per thread, and a thread starts with the mode of the thread that created it.
Torch's worker threads that started before the mode was set keep computing with subnormals
(here: always the BLAS threads behind matrix products, in one case of three a share of an
element-wise product), so the mode must be set before the process's first parallel torch
operation. ``shapecorr``'s commands that run torch set it first thing
(:func:`shapecorr.cli.main`); :func:`shapecorr.training.loop.train` sets it too and says so when
threads started earlier did not take it. Both put the calling thread back in the mode it
had when they return (:func:`flushing`): code that needs IEEE subnormals there (Python's
own floats, NumPy, Hypothesis, which refuses to run without them) finds them again.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

import torch

#: What :func:`shapecorr.training.loop.train` logs when :func:`flush_denormals` could not reach
#: every thread.
NOT_EVERYWHERE = (
    "warning: subnormal floats are not flushed to zero in all of torch's CPU threads (torch's "
    "BLAS threads started before shapecorr.runtime.denormals.flush_denormals() ran, or this CPU "
    "cannot flush); CPU training can slow down several-fold as the network grows confident. "
    "Call flush_denormals() before any other torch work, or use the shapecorr command."
)


def flush_denormals() -> bool:
    """Flush subnormal floats to zero, as inputs and as results, from now on in this thread
    and in every torch CPU thread started after it (:func:`torch.set_flush_denormal`).

    Returns :func:`flushed`: False when threads started earlier (those behind matrix
    products) keep computing with subnormals, or the CPU has no such mode."""
    torch.set_flush_denormal(True)
    return flushed()


@contextlib.contextmanager
def flushing() -> Iterator[bool]:
    """Subnormals flushed to zero within the block (:func:`flush_denormals`, whose answer
    it yields); after it, the calling thread computes with them again if it did before.
    Torch threads started within the block keep flushing."""
    before = this_thread_flushes()
    try:
        yield flush_denormals()
    finally:
        torch.set_flush_denormal(before)


def this_thread_flushes() -> bool:
    """Whether the calling thread flushes subnormals to zero: half the smallest normal
    double, computed here, comes out 0."""
    smallest = sys.float_info.min  # read at run time: a literal quotient would be folded
    return smallest / 2 == 0.0


def flushed() -> bool:
    """Whether this thread and torch's CPU worker threads flush subnormals to zero.

    A probe: an element-wise product and a matrix product over enough entries for torch to
    share them among its threads, whose exact results (1e-40) are subnormal; all come out
    zero only where every thread that took part flushes. Cheap beside a training step."""
    x = torch.full((1 << 22,), 1e-20, dtype=torch.float32)
    a = torch.full((512, 64), 1e-20, dtype=torch.float32)
    return not (bool(torch.count_nonzero(x * x)) or bool(torch.count_nonzero(a @ a.T)))
