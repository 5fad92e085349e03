"""Training with the patch operators on disk against holding them all in memory.

    python benches/timing/operators_on_disk.py [--cache cache/faust_r3] [--train 20] [--test 2]
        [--config configs/full.toml] [--operator-memory GB] [--threads N] [--json OUT|-]

``shapecorr train --operators-on-disk`` keeps no patch matrix beyond ``--operator-memory``
and reads each from its cache file while the step before runs. This bench trains one epoch
of the same config on the same shapes (the first ``--train`` training shapes and ``--test``
test shapes of a precomputed cache, linked into a temporary cache) both ways, each in its
own process, and prints each side's time for the epoch (training steps and test pass, not
the loading before it), its time to load the shapes, and its peak resident memory, with the
ratios. Both sides get the same ``--operator-memory`` for the spectral forms (default 0:
every spectral form is rebuilt at each use, as for most shapes of a FAUST run at 3 %), so
the difference is the patch matrices alone. The weights after the epoch must be equal: the
bench fails otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import machine_info, write_json

ROOT = Path(__file__).resolve().parents[2]

CHILD = """
import dataclasses, json, resource, sys, time, torch
from shapecorr.nn import network
from shapecorr.training import loop as train
cache, run, config, budget, on_disk = sys.argv[1:6]
net, training = network.load_config(config)
training = dataclasses.replace(training, epochs=1)
t0 = time.perf_counter()
loaded = []
real_load = train.load_shapes
def timed_load(*a, **k):
    out = real_load(*a, **k)
    loaded.append(time.perf_counter() - t0)
    return out
train.load_shapes = timed_load
rows = train.train(cache, run, net, training, progress=False, log=lambda m: None,
                   operator_memory=float(budget) * 1e9, operators_on_disk=on_disk == "1")
weights = torch.load(f"{run}/model.pt", weights_only=False)["model"]
print(json.dumps({
    "load_s": loaded[0],
    "epoch_s": rows[-1]["seconds"],
    "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
    "train_loss": rows[-1]["train_loss"],
    "checksum": float(sum(v.double().sum() for v in weights.values())),
}))
"""


def subset(cache: Path, n_train: int, n_test: int, into: Path) -> list[str]:
    """Link the first ``n_train`` training and ``n_test`` test files of ``cache`` into
    ``into``; returns their names."""
    sys.path.insert(0, str(ROOT / "python"))
    from shapecorr.cache import CacheDir

    picked, want = [], {"train": n_train, "test": n_test}
    for path, meta in CacheDir(cache).metas():
        split = meta.get("split", "train")
        if want.get(split, 0) > 0:
            want[split] -= 1
            (into / path.name).symlink_to(path.resolve())
            picked.append(path.name)
    if any(want.values()):
        raise SystemExit(f"{cache} has too few shapes for --train {n_train} --test {n_test}")
    return picked


def side(cache: Path, run: Path, config: str, budget: float, on_disk: bool, threads: int) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    args = [sys.executable, "-c", CHILD, str(cache), str(run), config, str(budget)]
    out = subprocess.run(
        [*args, "1" if on_disk else "0"], env=env, capture_output=True, text=True, check=False
    )
    if out.returncode:
        raise SystemExit(f"training failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=str(ROOT / "cache" / "faust_r3"))
    ap.add_argument("--train", type=int, default=20)
    ap.add_argument("--test", type=int, default=2)
    ap.add_argument("--config", default=str(ROOT / "configs" / "full.toml"))
    ap.add_argument("--operator-memory", type=float, default=0.0, metavar="GB")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", default=None)
    ns = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sub = Path(tmp) / "cache"
        sub.mkdir()
        names = subset(Path(ns.cache), ns.train, ns.test, sub)
        results = {}
        for label, on_disk in (("held", False), ("on_disk", True)):
            results[label] = side(
                sub, Path(tmp) / label, ns.config, ns.operator_memory, on_disk, ns.threads
            )
    held, disk = results["held"], results["on_disk"]
    if held["checksum"] != disk["checksum"] or held["train_loss"] != disk["train_loss"]:
        raise SystemExit(f"the two runs trained differently: {held} against {disk}")
    ratios = {
        "epoch_time_ratio": disk["epoch_s"] / held["epoch_s"],
        "load_time_ratio": disk["load_s"] / held["load_s"],
        "peak_rss_ratio": disk["peak_rss_gb"] / held["peak_rss_gb"],
    }
    print(f"{len(names)} shapes of {ns.cache} ({ns.train} train, {ns.test} test), 1 epoch:")
    for label, r in results.items():
        print(
            f"  {label:8s} epoch {r['epoch_s']:7.1f} s  load {r['load_s']:6.1f} s  "
            f"peak RSS {r['peak_rss_gb']:5.2f} GB"
        )
    print(
        f"  on disk / held: epoch {ratios['epoch_time_ratio']:.3f}x, load "
        f"{ratios['load_time_ratio']:.3f}x, peak memory {ratios['peak_rss_ratio']:.3f}x "
        "(same weights)"
    )
    if ns.json:
        doc = {"machine": machine_info(), "settings": vars(ns), "results": results, **ratios}
        write_json(doc, ns.json)


if __name__ == "__main__":
    main()
