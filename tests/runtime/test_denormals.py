"""Subnormal floats flushed to zero in every torch CPU thread (:mod:`shapecorr.runtime.denormals`).

The mode is per thread and fixed when a thread starts, so each case runs in a fresh process
with two torch threads."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch")

pytestmark = pytest.mark.skipif(
    platform.machine().lower() not in ("x86_64", "amd64"),
    reason="FTZ/DAZ as tested here are x86's; other CPUs may flush differently or not at all",
)

START = "import torch\ntorch.set_num_threads(2)\nfrom shapecorr.runtime import denormals\n"


def _run(code: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", START + code], capture_output=True, text=True, check=True
    )
    return out.stdout.split()


def test_torch_computes_with_subnormals_by_default():
    assert _run("print(denormals.flushed())") == ["False"]


def test_set_first_it_reaches_every_thread():
    code = "print(denormals.flush_denormals())\nx = torch.full((1 << 22,), 1e-20)\n"
    code += "a = torch.full((1024, 64), 1e-20)\nprint(int((x * x).count_nonzero()))\n"
    code += "print(int((a @ a.T).count_nonzero()), int((x * x).sum() == 0))\n"
    assert _run(code) == ["True", "0", "0", "1"]


def test_set_after_a_matrix_product_it_misses_the_blas_threads():
    """The threads behind matrix products keep the mode they started with: the probe sees
    them, and :func:`shapecorr.training.loop.train` logs :data:`NOT_EVERYWHERE` in that case."""
    code = "a = torch.randn(512, 512)\na @ a\nprint(denormals.flush_denormals())\n"
    code += "b = torch.full((512, 64), 1e-20)\nc = b @ b.T\n"
    code += "print(int(c.count_nonzero()) > 0, int(c.count_nonzero()) < c.numel())\n"
    assert _run(code) == ["False", "True", "True"]  # some threads flush, some do not


def test_flushing_restores_the_calling_thread():
    """Inside the block every thread flushes; after it the calling thread computes with
    subnormals again, as Python's floats (and Hypothesis, which checks) expect."""
    code = "print(denormals.this_thread_flushes())\nwith denormals.flushing() as everywhere:\n"
    code += "    print(everywhere, denormals.this_thread_flushes(), denormals.flushed())\n"
    code += "print(denormals.this_thread_flushes())\n"
    assert _run(code) == ["False", "True", "True", "True", "False"]


def test_the_command_line_flushes_from_before_any_torch_work():
    code = "from shapecorr import cli\n"
    code += "cli.train_command = lambda ns: print(denormals.flushed()) or 0\n"
    code += "print(cli.main(['train']), denormals.this_thread_flushes())\n"
    assert _run(code) == ["True", "0", "False"]
