"""Memory settings for torch on the CPU."""

from __future__ import annotations

import os


def prefer_huge_pages(environ=os.environ) -> None:
    """Back torch's large CPU tensors with transparent huge pages (``THP_MEM_ALLOC_ENABLE=1``,
    torch's own switch) unless the environment already sets the variable (``=0`` turns it off).

    Without it every fresh 4 KiB page of a tensor of 2 MiB or more costs a page fault; with
    it a training step faults far less and runs faster at the same peak memory
    (``benches/timing/train_step.py --thp`` measures both). Torch reads the variable when it first
    allocates a large tensor, so the command line calls this before any command runs."""
    environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")
