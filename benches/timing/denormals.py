"""One training step of a trained network, subnormal floats flushed to zero against not.

    python benches/timing/denormals.py --run RUN --sample FILE.npz [--threads N] [--repeat N]
        [--json OUT|-]

``RUN`` is a training run's folder (its ``last.pt``: the network, its weights and Adam's
state after the run's latest epoch) and ``FILE.npz`` one training sample of the cache it was
trained on. The step is :func:`shapecorr.training.loop.step_loss`, backward and Adam's step, as
``shapecorr train`` takes it. Each side runs in its own process, because the mode is per
thread and fixed when torch's threads start: ``flushed`` calls
:func:`shapecorr.runtime.denormals.flush_denormals` first thing, ``unflushed`` leaves torch's
default (x86 computes with subnormals, in microcode). Both start from the checkpoint with
the same dropout seed, so their first losses agree.

Only a trained network shows the difference: its softmax over the reference vertices is
confident, and most of it is subnormal; each side also counts the subnormal entries of that
softmax and of the logits' gradient in its first step. Times are medians over the repeats
after that first step.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import child_json, machine_info, write_json


def run_side(args) -> dict:
    """Time one side (``args.only``) in this process."""
    import torch

    from shapecorr.runtime import denormals

    if args.only == "flushed":
        denormals.flush_denormals()  # before any torch thread starts
    if args.threads:
        torch.set_num_threads(args.threads)
    from shapecorr import cache
    from shapecorr.nn.layers import TorchPatchOperator
    from shapecorr.nn.network import NetworkConfig, build_model, select_descriptors
    from shapecorr.training.loop import Shape, step_loss

    ckpt = torch.load(Path(args.run) / "last.pt", map_location="cpu", weights_only=False)
    net = NetworkConfig(**ckpt["network"])
    model = build_model(net, ckpt["in_dim"], ckpt["n_classes"])
    model.load_state_dict(ckpt["model"])
    train = ckpt["train"]
    opt = torch.optim.Adam(model.parameters(), lr=train["lr"], weight_decay=train["weight_decay"])
    opt.load_state_dict(ckpt["optimizer"])
    s = cache.read_sample(Path(args.sample))
    x = select_descriptors(s.descriptors, s.descriptor_names, net.descriptors)
    shape = Shape(
        name=args.sample,
        split="train",
        x=torch.as_tensor(x.copy()),
        op=TorchPatchOperator.from_sample(s),
        labels=torch.from_numpy(s.labels),
    )
    model.train()
    tiny = torch.finfo(torch.float32).tiny

    def shares(t: torch.Tensor) -> tuple[float, float]:
        """(share of subnormal entries, share below the smallest normal float, 0 included)."""
        below = t.abs() < tiny
        return float((below & (t != 0)).sum()) / t.numel(), float(below.sum()) / t.numel()

    counts: dict[str, tuple[float, float]] = {}

    def watch(module, inputs, logits):  # the first step's logits (V, n_classes)
        counts["softmax"] = shares(torch.softmax(logits.detach(), 1))
        logits.register_hook(lambda g: counts.__setitem__("logits_grad", shares(g)))

    def step() -> float:
        opt.zero_grad(set_to_none=True)
        loss, _, _ = step_loss(model, shape)
        loss.backward()
        opt.step()
        return float(loss)

    hook = model.register_forward_hook(watch)
    torch.manual_seed(0)
    first_loss = step()
    hook.remove()
    times = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    return {
        "side": args.only,
        "epoch": ckpt["epoch"] + 1,
        "vertices": int(shape.x.shape[0]),
        "classes": int(ckpt["n_classes"]),
        "threads": torch.get_num_threads(),
        "flushed": denormals.flushed(),
        "first_loss": first_loss,
        "subnormal_softmax": counts["softmax"][0],
        "below_normal_softmax": counts["softmax"][1],
        "subnormal_logits_grad": counts["logits_grad"][0],
        "below_normal_logits_grad": counts["logits_grad"][1],
        "step_s": statistics.median(times),
        "step_all_s": times,
    }


def run_child(args, side: str) -> dict:
    cmd = [sys.executable, __file__, "--only", side, "--json", "-"]
    cmd += ["--run", args.run, "--sample", args.sample, "--repeat", str(args.repeat)]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    return child_json(cmd)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a run folder with last.pt")
    parser.add_argument("--sample", required=True, help="a training sample of its cache (.npz)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--repeat", type=int, default=3, help="timed steps per side")
    parser.add_argument("--only", choices=["flushed", "unflushed"], help=argparse.SUPPRESS)
    parser.add_argument("--json", help="write the results as JSON to this file ('-': stdout)")
    args = parser.parse_args()
    if args.only:
        result = run_side(args)
        if args.json == "-":
            print(json.dumps(result))
        return

    sides = {side: run_child(args, side) for side in ("unflushed", "flushed")}
    off, on = sides["unflushed"], sides["flushed"]
    machine = machine_info()
    print(
        f"{args.run} after epoch {off['epoch']}, sample {args.sample}: {off['vertices']} "
        f"vertices, {off['classes']} classes; {machine['cpu_model']}, {machine['nproc']} "
        f"CPUs, torch threads {off['threads']}, load average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"{'training step':<28}{'median s':>10}   subnormal (below normal, 0 included) share "
        "of the softmax; of the logits' gradient"
    )
    for name, r in (("subnormals computed", off), ("subnormals flushed to zero", on)):
        print(
            f"{name:<28}{r['step_s']:>10.3f}   {100 * r['subnormal_softmax']:.1f} % "
            f"({100 * r['below_normal_softmax']:.1f} %); {100 * r['subnormal_logits_grad']:.1f}"
            f" % ({100 * r['below_normal_logits_grad']:.1f} %)"
        )
    print(f"flushing: {off['step_s'] / on['step_s']:.2f}x the step without")
    print(f"first-step loss: computed {off['first_loss']:.6f}, flushed {on['first_loss']:.6f}")
    if not on["flushed"] or off["flushed"]:
        print("WARNING: a side's threads were not in the mode it asked for")
    if args.json:
        doc = {"machine": machine, "run": args.run, "sample": args.sample} | sides
        write_json(doc, args.json)


if __name__ == "__main__":
    main()
