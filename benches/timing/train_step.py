"""One training step of a network config on a FAUST shape: ours against a naive torch reference.

    python benches/timing/train_step.py [--config configs/full.toml] [--cache FILE.npz]
        [--device cpu|cuda] [--threads N] [--repeat N] [--ref-repeat N] [--vertices N]
        [--layers] [--bf16] [--json OUT|-]

A step is forward, softmax cross-entropy over all V vertices, backward and one Adam step. Ours
is :func:`shapecorr.nn.network.build_model`: spectral GC layers with the precomputed transposes
of :mod:`shapecorr.nn.layers`, and a classifier that skips the gradient of the raw input. The
reference computes the same function the direct way: patches through ``torch.sparse.mm`` on a
COO tensor (torch's generic sparse autograd), the Nθ rotations as an einsum with the Nθ
explicitly rolled filters, and ``nn.Linear`` on the concatenation.

The shape is tr_reg_000 from ``$SHAPECORR_DATA`` (default ``<repo>/../shared/data``) with its
real patch operator (radius 1 % of the geodesic diameter, 5 × 16 bins) and random
descriptors of the config's width (795 for gv + HKS + SHOT): the timing does not depend on
descriptor values. ``--cache`` reads a precomputed sample instead, ``--synthetic N`` a built-in
synthetic figure of about N vertices (for machines without the benchmark data).
``--vertices N`` keeps the first N vertices' disks (rows and columns of the operator) to run
both at a reduced size.
``--layers`` also times each GC layer alone (forward + backward) for every algorithm.
``--bf16`` also times our step under bfloat16 autocast (``shapecorr train --precision bf16``:
dense products in bf16, sparse patch products and the loss in float32) and prints its speed-up
over our float32 step.
``--thp`` also times our step with torch's CPU allocator told to back large tensors with
transparent huge pages (``THP_MEM_ALLOC_ENABLE=1``, which ``shapecorr`` sets unless the
environment already does) against without (``=0``), with the page faults and system time of
each: every fresh 4 KiB page of a large tensor costs a page fault, a 2 MiB huge page one fault
for 512 of them.

Each side runs in its own process, so each reports its own peak memory (resident set size on
the CPU, ``torch.cuda.max_memory_allocated`` on CUDA). Times are medians over the repeats after
one warm-up step; the spectral operator's one-off build is reported apart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benches/common.py
from common import (
    FAUST_REL,
    child_json,
    data_root,
    write_json,
)

REPO = Path(__file__).resolve().parents[2]
BLOCK_WIDTHS = {"gv": 150, "hks": 101, "wks": 100, "shot": 544}


def load_inputs(args, blocks):
    """(descriptors (V, D) float32, patch csr (V·Nρ·Nθ, V), n_rho, n_theta, labels, source)."""
    from shapecorr.nn.network import select_descriptors

    if args.cache:
        from shapecorr.cache import read_sample

        s = read_sample(Path(args.cache))
        x = select_descriptors(s.descriptors, s.descriptor_names, blocks)
        c = s.meta["config"]
        m, n_rho, n_theta, labels = s.patch, c["n_rho"], c["n_theta"], s.labels
        source = f"cache {args.cache}"
    else:
        import shapecorr_rs as sc

        if args.synthetic:
            from shapecorr.data import datasets

            sample = datasets.synthetic(n_shapes=1, n_test=0, n_vertices=args.synthetic).samples[0]
            mesh, path = sc.Mesh(*sample.arrays()), f"synthetic figure ({args.synthetic} vertices)"
        else:
            path = data_root() / FAUST_REL
            if not path.is_file():
                raise SystemExit(
                    f"no FAUST mesh at {path}: set SHAPECORR_DATA, or pass --cache or --synthetic"
                )
            mesh = sc.load_mesh(path)
        op = mesh.patch_operator(0.01)
        m, n_rho, n_theta = op.matrix, op.n_rho, op.n_theta
        width = sum(BLOCK_WIDTHS[b] for b in blocks)
        x = np.random.default_rng(0).normal(size=(m.shape[1], width)).astype(np.float32)
        labels = np.arange(m.shape[1])  # the shape is its own reference
        source = f"{path} with RANDOM {width}-d descriptors (timing does not depend on values)"
    if args.vertices:
        n = min(args.vertices, m.shape[1])
        rows = np.arange(n * n_rho * n_theta)
        m = sp.csr_array(m[rows][:, np.arange(n)])
        x, labels = x[:n], labels[:n]
        source += f", REDUCED to its first {n} vertices"
    return x, sp.csr_array(m), n_rho, n_theta, np.asarray(labels), source


# ---------------------------------------------------------------------------------------------
# The naive reference
# ---------------------------------------------------------------------------------------------


def naive_gc(x, m_coo, weight, bias, n_rho, n_theta):
    """GC the direct way: (V, out, Nθ) from the patches and the Nθ rolled filters."""
    patches = torch.sparse.mm(m_coo, x).view(x.shape[0], n_rho, n_theta, x.shape[1])
    rolled = torch.stack([weight.roll(r, dims=3) for r in range(n_theta)])  # (r, o, c, ρ, θ)
    return torch.einsum("vptc,rocpt->vor", patches, rolled) + bias[:, None]


def naive_forward(model, x, m_coo):
    """``model``'s function (a :class:`shapecorr.nn.network.CorrespondenceNet`) evaluated with
    :func:`naive_gc` and ``nn.Linear`` on ``torch.cat``; shares the model's parameters."""
    c = model.config
    h = x if model.input_linear is None else torch.relu(model.input_linear(x))
    outputs = []
    for layer in model.gc:
        conv = layer.conv
        y = naive_gc(layer.dropout(h), m_coo, conv.weight, conv.bias, c.n_rho, c.n_theta)
        h = layer.norm(y.amax(dim=-1))
        h = torch.relu(h) if layer.relu else h
        outputs.append(h)
    if model.adjusted is not None:
        outputs = [torch.relu(lin(o)) for lin, o in zip(model.adjusted, outputs, strict=True)]
    parts = [x, *outputs] if c.concat else outputs[-1:]

    def cat_linear(layer, parts):
        return F.linear(torch.cat(parts, 1), torch.cat(list(layer.weights), 1), layer.bias)

    if model.hidden is None:
        return cat_linear(model.classifier, parts)
    h = cat_linear(model.hidden, parts)
    return model.classifier(h if c.classifier_rank is not None else torch.relu(h))


# ---------------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------------


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, repeat, device, warm_up=True):
    """(median seconds, all seconds) of ``repeat`` calls, after one warm-up call."""
    if warm_up:
        fn()
        sync(device)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def peak_memory_mb(device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def run_side(args) -> dict:
    """Time one side (``args.only``) in this process; returns its results."""
    from shapecorr.nn.layers import GeodesicConv, TorchPatchOperator, sparse_matmul
    from shapecorr.nn.network import build_model, load_config
    from shapecorr.training.loop import autocast

    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    net, train = load_config(args.config)
    x_np, m, n_rho, n_theta, labels_np, source = load_inputs(args, net.descriptors)
    torch.manual_seed(train.seed)
    x = torch.from_numpy(x_np).to(device)
    labels = torch.from_numpy(labels_np).to(device)
    n_classes = int(labels_np.max()) + 1
    model = build_model(net, x.shape[1], n_classes).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    result = {
        "side": args.only,
        "source": source,
        "vertices": int(x.shape[0]),
        "in_dim": int(x.shape[1]),
        "n_classes": n_classes,
        "patch_nnz": int(m.nnz),
        "threads": torch.get_num_threads(),
        "device": str(device),
    }

    bf16 = args.only == "ours-bf16"
    if args.only in ("ours", "ours-bf16"):
        op = TorchPatchOperator.from_scipy(m, n_rho, n_theta, device)
        t = time.perf_counter()
        spec = op.spectral()
        sync(device)
        result["spectral_build_s"] = time.perf_counter() - t
        result["spectral_triples"] = spec.n_groups
        result["spectral_components"] = spec.n_theta
        result["spectral_mb"] = spec.nbytes / 2**20

        def forward():
            return model(x, op)

        repeat = args.repeat
    else:
        m_coo = torch.sparse_coo_tensor(
            torch.from_numpy(np.stack(m.nonzero()).astype(np.int64)),
            torch.from_numpy(m.data.astype(np.float32)),
            m.shape,
        ).coalesce()
        m_coo = m_coo.to(device)

        def forward():
            return naive_forward(model, x, m_coo)

        repeat = args.ref_repeat

    def step():
        opt.zero_grad(set_to_none=True)
        with autocast(device, "bf16" if bf16 else "fp32"):  # as `shapecorr train` does
            logits = forward()
        loss = F.cross_entropy(logits.float(), labels, ignore_index=-1)
        loss.backward()
        opt.step()
        return loss

    # The warm-up step's loss: both sides start from the same parameters and dropout masks,
    # so they must agree on it.
    result["first_loss"] = float(step())
    sync(device)
    before = resource.getrusage(resource.RUSAGE_SELF)
    result["step_s"], result["step_all_s"] = timed(step, repeat, device, warm_up=False)
    after = resource.getrusage(resource.RUSAGE_SELF)
    # Per timed step, over all of the process's threads.
    result["minor_faults"] = (after.ru_minflt - before.ru_minflt) / repeat
    result["system_s"] = (after.ru_stime - before.ru_stime) / repeat
    result["user_s"] = (after.ru_utime - before.ru_utime) / repeat
    result["thp_mem_alloc"] = os.environ.get("THP_MEM_ALLOC_ENABLE", "")
    result["peak_mb"] = peak_memory_mb(device)

    if args.layers and not bf16:
        result["layers"] = []
        widths = [x.shape[1] if net.input_linear is None else net.input_linear, *net.gc_widths]
        for c_in, c_out in zip(widths[:-1], widths[1:], strict=True):
            h = torch.randn(x.shape[0], c_in, device=device, requires_grad=c_in != x.shape[1])
            for algorithm in ["spectral", "patch_fft"] if args.only == "ours" else ["naive"]:
                if algorithm == "naive":
                    gc = GeodesicConv(c_in, c_out, n_rho, n_theta).to(device)

                    def fb(gc=gc, h=h):
                        y = naive_gc(h, m_coo, gc.weight, gc.bias, n_rho, n_theta)
                        y.amax(-1).sum().backward()

                else:
                    gc = GeodesicConv(c_in, c_out, n_rho, n_theta, algorithm=algorithm).to(device)

                    def fb(gc=gc, h=h):
                        gc(h, op).amax(-1).sum().backward()

                if algorithm == "spectral":
                    n = args.repeat
                else:  # the slow ones: a 795-d input's patches alone are 1.75 GB on FAUST
                    n = 1 if c_in > 256 else args.ref_repeat
                t, _ = timed(fb, n, device)
                result["layers"].append(
                    {"in": c_in, "out": c_out, "algorithm": algorithm, "fwd_bwd_s": t}
                )
        # The patch operator's product alone, forward + backward, at 64 channels: ours against
        # torch's generic sparse autograd on the CSR (its backward transposes M every call)
        # and on a COO tensor.
        result["products"] = []
        h = torch.randn(x.shape[0], 64, device=device, requires_grad=True)
        grad = torch.randn(m.shape[0], 64, device=device)
        if args.only == "ours":
            products = {"sparse_matmul": lambda: sparse_matmul(op.matrix, op.matrix_t, h)}
        else:
            m_csr = m_coo.to_sparse_csr()
            products = {
                "torch.sparse.mm CSR": lambda: torch.sparse.mm(m_csr, h),
                "torch.sparse.mm COO": lambda: torch.sparse.mm(m_coo, h),
            }
        for name, product in products.items():
            n = args.repeat if args.only == "ours" else args.ref_repeat
            t, _ = timed(lambda product=product: product().backward(grad), n, device)
            result["products"].append({"name": name, "channels": 64, "fwd_bwd_s": t})
    return result


def run_child(args, side: str, env: dict[str, str] | None = None) -> dict:
    """Run one side in a fresh process, the environment updated with ``env``."""
    cmd = [sys.executable, __file__, "--only", side, "--json", "-"]
    flags = ("config", "cache", "device", "threads", "repeat", "ref_repeat", "vertices")
    for flag in (*flags, "synthetic"):
        value = getattr(args, flag)
        if value not in (None, False):
            cmd += [f"--{flag.replace('_', '-')}", str(value)]
    if args.layers:
        cmd.append("--layers")
    child_env = {**os.environ, **(env or {})}
    return child_json(cmd, child_env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(REPO / "configs" / "full.toml"))
    parser.add_argument("--cache", help="a precomputed sample (.npz) to use instead of FAUST")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--repeat", type=int, default=5, help="timed steps, ours")
    parser.add_argument("--ref-repeat", type=int, default=2, help="timed steps, reference")
    parser.add_argument("--vertices", type=int, help="keep only the first N vertices")
    parser.add_argument(
        "--synthetic", type=int, metavar="N", help="a built-in synthetic figure of about N vertices"
    )
    parser.add_argument("--layers", action="store_true", help="also time each GC layer")
    parser.add_argument("--bf16", action="store_true", help="also time ours under bf16 autocast")
    parser.add_argument(
        "--thp",
        action="store_true",
        help="also time ours with THP_MEM_ALLOC_ENABLE=0 against =1 (huge pages for tensors)",
    )
    parser.add_argument(
        "--only", choices=["ours", "reference", "ours-bf16"], help=argparse.SUPPRESS
    )
    parser.add_argument("--json", help="write the results as JSON to this file ('-': stdout)")
    args = parser.parse_args()

    if args.only:
        result = run_side(args)
        if args.json == "-":
            print(json.dumps(result))
        return

    ours = run_child(args, "ours")
    ref = run_child(args, "reference")
    half = run_child(args, "ours-bf16") if args.bf16 else None
    thp = (
        {v: run_child(args, "ours", {"THP_MEM_ALLOC_ENABLE": v}) for v in ("0", "1")}
        if args.thp
        else None
    )
    machine = f"{platform.node()} {platform.processor() or platform.machine()}, " + (
        f"{os.cpu_count()} CPUs" if args.device == "cpu" else args.device
    )
    print(f"shape: {ours['source']}")
    print(
        f"V = {ours['vertices']}, input {ours['in_dim']}-d, {ours['n_classes']} classes, patch "
        f"nnz {ours['patch_nnz']}; config {args.config}; {machine}; torch threads "
        f"{ours['threads']}; load average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"spectral operator: {ours['spectral_triples']} linked (v, ρ, u) × "
        f"{ours['spectral_components']} components, {ours['spectral_mb']:.0f} MB, built "
        f"once in {ours['spectral_build_s']:.2f} s"
    )
    env_thp = os.environ.get("THP_MEM_ALLOC_ENABLE", "unset")
    print(
        f"{'training step':<38}{'median s':>10}{'peak MB':>10}{'faults':>10}{'sys s':>8}"
        f"{'user s':>8}  repeats"
    )
    sides = [
        (f"ours (shapecorr.nn.network), THP {env_thp}", ours),
        (f"naive torch reference, THP {env_thp}", ref),
    ]
    if half:
        sides.append(("ours, bf16 autocast", half))
    if thp:
        sides += [(f"ours, THP_MEM_ALLOC_ENABLE={v}", r) for v, r in thp.items()]
    for name, r in sides:
        print(
            f"{name:<38}{r['step_s']:>10.3f}{r['peak_mb']:>10.0f}{r['minor_faults']:>10.0f}"
            f"{r['system_s']:>8.2f}{r['user_s']:>8.2f}  {len(r['step_all_s'])}"
        )
    print("(faults, sys s and user s: per timed step, all threads of the side's process)")
    print(f"speed-up: {ref['step_s'] / ours['step_s']:.1f}x")
    print(f"first-step loss: ours {ours['first_loss']:.6f}, reference {ref['first_loss']:.6f}")
    if half:
        print(
            f"bf16 autocast: {ours['step_s'] / half['step_s']:.2f}x our float32 step, "
            f"first-step loss {half['first_loss']:.6f}"
        )
    if thp:
        print(
            f"huge pages for tensors: {thp['0']['step_s'] / thp['1']['step_s']:.2f}x the step "
            f"without, {thp['0']['minor_faults'] / max(thp['1']['minor_faults'], 1):.0f}x "
            "fewer page faults"
        )
    if args.layers:
        print(f"{'GC layer fwd+bwd':<38}{'median s':>10}")
        for r in ours["layers"] + ref["layers"]:
            name = f"{r['in']}->{r['out']} {r['algorithm']}"
            print(f"{name:<38}{r['fwd_bwd_s']:>10.3f}")
        print(f"{'patch operator product, 64 ch, fwd+bwd':<38}{'median s':>10}")
        for r in ours["products"] + ref["products"]:
            print(f"{r['name']:<38}{r['fwd_bwd_s']:>10.3f}")
    if args.json:
        doc = {"machine": machine, "config": args.config, "ours": ours, "reference": ref}
        if half:
            doc["ours_bf16"] = half
        if thp:
            doc["ours_thp"] = thp
        write_json(doc, args.json)


if __name__ == "__main__":
    main()
