"""The CLI's default of huge pages for torch's CPU tensors
(:func:`shapecorr.runtime.memory.prefer_huge_pages`)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from shapecorr.runtime.memory import prefer_huge_pages

pytest.importorskip("torch")

THP = Path("/sys/kernel/mm/transparent_hugepage/enabled")

# Page faults of allocating and filling fresh 64 MiB tensors, in a process of its own.
FAULTS = """
import resource, torch
torch.set_num_threads(1)
torch.ones(1)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(4):
    t = torch.empty(16 * 2**20)  # 64 MiB of float32
    t.fill_(1.0)
    del t
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def test_sets_the_switch_and_keeps_the_users():
    env: dict[str, str] = {}
    prefer_huge_pages(env)
    assert env == {"THP_MEM_ALLOC_ENABLE": "1"}
    env = {"THP_MEM_ALLOC_ENABLE": "0"}
    prefer_huge_pages(env)
    assert env == {"THP_MEM_ALLOC_ENABLE": "0"}


@pytest.mark.skipif(
    not THP.is_file() or "[never]" in THP.read_text(), reason="no transparent huge pages here"
)
def test_torch_takes_fewer_page_faults_with_it():
    def faults(value: str) -> int:
        env = {**os.environ, "THP_MEM_ALLOC_ENABLE": value}
        out = subprocess.run(
            [sys.executable, "-c", FAULTS], env=env, capture_output=True, text=True, check=True
        )
        return int(out.stdout.split()[-1])

    without, with_ = faults("0"), faults("1")
    # 4 × 16,384 faults of 4 KiB pages without (65,556 measured here); with huge pages
    # 2,192 measured here, 2 MiB pages and what else the allocator touches.
    assert without > 4 * 16_384 * 0.9
    assert with_ * 4 < without, (with_, without)
