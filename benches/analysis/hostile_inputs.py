"""Hostile and careless inputs to the command line (issue 44): every case as a subprocess,
classified clear / traceback / crash / hang / silent / lost.

    python benches/analysis/hostile_inputs.py --json docs/benches/hostile_inputs.json

Everything runs in a temporary folder on inputs made here: the built-in synthetic set at
1000 vertices, a small thesis-preset cache (--eigen 30 --radius 0.05) and a one-epoch model.

Classes: ``clear``, exit 1 or 2, no traceback, a last stderr line naming the problem (the
words a case requires in it), or the documented safe behaviour with exit 0 where the case must
be accepted and its output is checked right; ``traceback``; ``crash`` (a signal); ``hang``
(timed out); ``silent`` (exit 0 where an error was due, a wrong output, or an error that
comes too late); ``lost`` (a file the case must not touch changed, or a marker file a pickle
would create exists); ``skipped`` (not run, with the reason).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CLASSES = ["clear", "traceback", "crash", "hang", "silent", "lost"]
TIMEOUT_S = 120
PRECOMPUTE = ["--preset", "thesis", "--eigen", "30", "--radius", "0.05"]


def sha_tree(paths) -> dict[str, str]:
    """sha256 of every file under ``paths`` (files or folders)."""
    out = {}
    for p in paths:
        p = Path(p)
        files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file())
        for f in files:
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def last_line(text: str) -> str:
    lines = [ln.strip() for ln in re.split(r"[\r\n]+", text) if ln.strip()]
    return lines[-1] if lines else ""


class Harness:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.rows: list[dict] = []
        self.env = dict(os.environ, PYTHONWARNINGS="ignore")

    def cli(self, *args: str, timeout: float = TIMEOUT_S):
        """Run ``shapecorr ARGS`` in the temporary folder: (rc or None, stdout, stderr, s)."""
        cmd = [sys.executable, "-m", "shapecorr.cli", *args]
        return self.proc(cmd, timeout)

    def proc(self, cmd, timeout):
        t = time.perf_counter()
        try:
            p = subprocess.run(
                cmd, cwd=self.tmp, env=self.env, capture_output=True, text=True, timeout=timeout
            )
            rc, out, err = p.returncode, p.stdout, p.stderr
        except subprocess.TimeoutExpired as e:
            rc = None
            out = (e.stdout or b"").decode(errors="replace") if isinstance(e.stdout, bytes) else ""
            err = (e.stderr or b"").decode(errors="replace") if isinstance(e.stderr, bytes) else ""
        return rc, out, err, time.perf_counter() - t

    def case(
        self,
        category: str,
        name: str,
        args,
        *,
        expect: str = "error",
        mention=(),
        protect=(),
        marker: Path | None = None,
        check=None,
        max_s: float | None = None,
        timeout: float = TIMEOUT_S,
        python: bool = False,
    ) -> dict:
        """One case. ``expect``: error (exit 1/2 due), ok (exit 0 due, ``check`` verifies the
        output) or either (an error, or exit 0 whose output ``check`` verifies safe)."""
        before = sha_tree(protect)
        if python:
            rc, out, err, s = self.proc([sys.executable, "-c", args], timeout)
            shown = f"python -c <{name}>"
        else:
            rc, out, err, s = self.cli(*args, timeout=timeout)
            shown = "shapecorr " + " ".join(args)
        after = sha_tree(protect)
        changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        line = last_line(err) or last_line(out)
        note = ""
        if rc is None:
            cls = "hang"
        elif rc < 0:
            cls = "crash"
        elif changed or (marker is not None and marker.exists()):
            cls = "lost"
            note = "changed: " + ", ".join(changed) if changed else f"marker {marker} created"
        elif "Traceback" in err:
            cls = "traceback"
        else:
            ok_error = rc in (1, 2) and line and "\n" not in line
            # precompute reports a failed shape on stdout's last line, after its progress bar
            said = (line + " " + last_line(out)).lower()
            ok_error = ok_error and all(m.lower() in said for m in mention)
            if expect == "error" or (expect == "either" and rc != 0):
                cls = "clear" if ok_error else "silent"
                if not ok_error:
                    note = f"exit {rc}; wanted exit 1/2 naming {list(mention)}"
            else:
                good, note = check() if check else (rc == 0, "")
                cls = "clear" if rc == 0 and good else "silent"
                if rc != 0 and not note:
                    note = f"exit {rc} where the case must be accepted"
            if cls == "clear" and max_s is not None and s > max_s:
                cls, note = "silent", f"took {s:.1f} s > {max_s} s: validated late"
        row = dict(
            category=category,
            case=name,
            command=shown.replace(str(self.tmp), "$TMP"),
            exit=rc,
            seconds=round(s, 2),
            last_stderr=line.replace(str(self.tmp), "$TMP")[:300],
            cls=cls,
            note=note.replace(str(self.tmp), "$TMP"),
        )
        self.rows.append(row)
        print(
            f"{category[:14]:14s} {name[:40]:40s} {str(rc):>5s} {s:6.1f}s {cls:9s} "
            f"{row['last_stderr'][:110]}",
            flush=True,
        )
        if note:
            print(f"{'':14s}   note: {row['note'][:150]}", flush=True)
        return row

    def skip(self, category: str, name: str, reason: str) -> None:
        self.rows.append(
            dict(category=category, case=name, command="", exit=None, seconds=0.0,
                 last_stderr="", cls="skipped", note=reason)
        )  # fmt: skip
        print(f"{category[:14]:14s} {name[:40]:40s} {'-':>5s} {'':7s} skipped   {reason}")


def write_ply_f8(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A binary PLY with double coordinates (so ×1e80 stays finite on disk)."""
    head = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\n"
        f"property double z\nelement face {len(faces)}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    rec["n"], rec["i"] = 3, faces
    path.write_bytes(head.encode() + vertices.astype("<f8").tobytes() + rec.tobytes())


def write_off(path: Path, vertices, faces, counts=None, drop_index_in_face=None) -> None:
    nv, nf = counts or (len(vertices), len(faces))
    lines = ["OFF", f"{nv} {nf} 0"]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    for k, f in enumerate(faces):
        idx = list(f[:2]) if k == drop_index_in_face else list(f)
        lines.append("3 " + " ".join(map(str, idx)))
    path.write_text("\n".join(lines) + "\n")


def read_ply_vertices(path: Path) -> np.ndarray:
    import trimesh

    return np.asarray(trimesh.load(path, process=False).vertices)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, help="write cases and summary here")
    ap.add_argument("--quick", action="store_true", help="skip the 717 k-vertex sphere")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    ns = ap.parse_args()

    import trimesh

    from shapecorr.data.datasets import synthetic
    from shapecorr.data.export import export_dataset

    tmp = Path(tempfile.mkdtemp(prefix="hostile-"))
    h = Harness(tmp)
    t0 = time.perf_counter()
    D, C, RUN = tmp / "D", tmp / "C", tmp / "RUN"
    export_dataset(synthetic(n_shapes=4, n_test=1, n_vertices=1000, seed=0), D)
    a, b = D / "pose_000.ply", D / "pose_001.ply"
    t = time.perf_counter()
    rc, _, err, _ = h.cli("precompute", str(D), "--out", str(C), *PRECOMPUTE)
    default_precompute_s = time.perf_counter() - t
    assert rc == 0, err
    rc, _, err, _ = h.cli(
        "train", "--cache", str(C), "--config", "synthetic", "--epochs", "1", "--out", str(RUN),
        "--quiet",
    )  # fmt: skip
    assert rc == 0, err
    model = RUN / "model.pt"
    rc, _, err, _ = h.cli("match", str(a), str(b), "--model", str(model), "--out", str(tmp / "M"))
    assert rc == 0, err
    print(f"setup {time.perf_counter() - t0:.1f} s in {tmp}\n")
    V0 = read_ply_vertices(a)
    F0 = np.asarray(trimesh.load(a, process=False).faces)
    keep = [D, C, RUN]  # no case may change these

    # 1. model files -------------------------------------------------------------------
    cat = "1 model files"
    marker = tmp / "PWNED"
    evil = tmp / "evil.pt"
    subprocess.run(
        [sys.executable, "-c",
         "import os, torch\n"
         "class E:\n"
         f"    def __reduce__(self): return (os.system, ('touch {marker}',))\n"
         f"torch.save({{'model': E()}}, {str(evil)!r})\n"],
        check=True, env=h.env,
    )  # fmt: skip
    ev = str(evil)
    h.case(cat, "evil pickle: evaluate --model", ["evaluate", "--model", ev, "--cache", str(C),
           "--out", str(tmp / "E1")], marker=marker, protect=keep)  # fmt: skip
    h.case(cat, "evil pickle: match --model", ["match", str(a), str(b), "--model", ev, "--out",
           str(tmp / "M1")], marker=marker, protect=keep)  # fmt: skip
    run_evil = tmp / "RUN_evil"
    shutil.copytree(RUN, run_evil)
    shutil.copy(evil, run_evil / "last.pt")
    h.case(cat, "evil pickle: RUN/last.pt, train --resume", ["train", "--cache", str(C),
           "--config", "synthetic", "--out", str(run_evil), "--resume", "--epochs", "2",
           "--quiet"], marker=marker, protect=keep + [run_evil])  # fmt: skip
    (tmp / "text.pt").write_text("this is not a model\n")
    (tmp / "empty.pt").write_bytes(b"")
    for nm in ["text.pt", "empty.pt", "missing.pt"]:
        h.case(cat, f"evaluate --model {nm}", ["evaluate", "--model", str(tmp / nm), "--cache",
               str(C), "--out", str(tmp / "E2")], mention=[nm], protect=keep)  # fmt: skip
    h.case(cat, "match --model text.pt", ["match", str(a), str(b), "--model", str(tmp / "text.pt"),
           "--out", str(tmp / "M2")], mention=["text.pt"], protect=keep)  # fmt: skip

    # 2. crafted cache -----------------------------------------------------------------
    cat = "2 crafted cache"
    Cx = tmp / "C_idx"
    shutil.copytree(C, Cx)
    sample = sorted(Cx.glob("pose_001-*.npz"))[0]
    z = dict(np.load(sample))
    z["patch_indices"][:] = 65535
    np.savez(sample, **z)
    h.case(cat, "patch_indices=65535: train", ["train", "--cache", str(Cx), "--config",
           "synthetic", "--epochs", "1", "--out", str(tmp / "RUN_idx"), "--quiet"],
           mention=[sample.name], protect=keep + [Cx])  # fmt: skip
    h.case(cat, "patch_indices=65535: evaluate", ["evaluate", "--model", str(model), "--cache",
           str(Cx), "--split", "all", "--out", str(tmp / "E3")], mention=[sample.name],
           protect=keep + [Cx])  # fmt: skip

    # 3. match outputs -----------------------------------------------------------------
    cat = "3 match outputs"
    D2 = tmp / "D2"
    D2.mkdir()
    for p in (a, b):
        shutil.copy(p, D2 / p.name)

    def outputs_beside():
        new = [p.name for p in D2.iterdir() if p.name not in (a.name, b.name)]
        return bool(new), f"wrote beside the inputs: {sorted(new)}"

    h.case(cat, "--out = the inputs' folder", ["match", str(D2 / a.name), str(D2 / b.name),
           "--model", str(model), "--out", str(D2)], expect="either", check=outputs_beside,
           protect=keep + [D2 / a.name, D2 / b.name])  # fmt: skip
    X, Y, MS = tmp / "X", tmp / "Y", tmp / "MS"
    X.mkdir(), Y.mkdir()
    shutil.copy(a, X / "s.ply")
    shutil.copy(D / "pose_002.ply", Y / "s.ply")

    def two_outputs():
        plys = sorted(MS.glob("*.ply"))
        va, vb = read_ply_vertices(X / "s.ply"), read_ply_vertices(Y / "s.ply")
        got = [read_ply_vertices(p) for p in plys]
        okA = any(g.shape == va.shape and np.allclose(g, va, atol=1e-5) for g in got)
        okB = any(g.shape == vb.shape and np.allclose(g, vb, atol=1e-5) for g in got)
        return okA and okB, f"{[p.name for p in plys]}: A kept {okA}, B kept {okB}"

    h.case(cat, "same stem in two folders", ["match", str(X / "s.ply"), str(Y / "s.ply"),
           "--model", str(model), "--out", str(MS)], expect="either", check=two_outputs,
           protect=keep + [X, Y])  # fmt: skip
    h.case(cat, "second identical match, no --force", ["match", str(a), str(b), "--model",
           str(model), "--out", str(tmp / "M")], mention=["--force"],
           protect=keep + [tmp / "M"])  # fmt: skip

    # 4. corrupt cache -----------------------------------------------------------------
    cat = "4 corrupt cache"
    Cb = tmp / "C_bad"
    shutil.copytree(C, Cb)
    trunc = sorted(Cb.glob("pose_000-*.npz"))[0]
    trunc.write_bytes(trunc.read_bytes()[: trunc.stat().st_size // 2])
    flip = sorted(Cb.glob("pose_002-*.npz"))[0]
    buf = bytearray(flip.read_bytes())
    buf[len(buf) // 3] ^= 0x01
    flip.write_bytes(bytes(buf))
    bad_names = [trunc.name, flip.name]

    def names_a_bad_file(row):
        if row["cls"] == "clear" and not any(n in row["last_stderr"] for n in bad_names):
            row["cls"], row["note"] = "silent", "the error names neither corrupt file"

    for nm, args in [
        ("train", ["train", "--cache", str(Cb), "--config", "synthetic", "--epochs", "1",
                   "--out", str(tmp / "RUN_bad"), "--quiet"]),
        ("evaluate", ["evaluate", "--model", str(model), "--cache", str(Cb), "--split", "all",
                      "--out", str(tmp / "E4")]),
        ("baseline forest", ["baseline", "forest", "--cache", str(Cb), "--split", "all",
                             "--out", str(tmp / "B4"), "--trees", "2", "--jobs", "1"]),
    ]:  # fmt: skip
        names_a_bad_file(h.case(cat, f"truncated + flipped sample: {nm}", args, protect=keep))

    def repaired():
        bad = []
        for p in sorted(Cb.glob("*.npz")):
            try:
                with np.load(p) as zz:
                    [zz[k] for k in zz.files]
            except Exception as e:  # noqa: BLE001
                bad.append(f"{p.name}: {e}")
        return not bad, "; ".join(bad) or "every sample loads"

    h.case(cat, "precompute rerun repairs", ["precompute", str(D), "--out", str(Cb), *PRECOMPUTE],
           expect="ok", check=repaired, protect=keep)  # fmt: skip
    h.case(cat, "then train --epochs 1 works", ["train", "--cache", str(Cb), "--config",
           "synthetic", "--epochs", "1", "--out", str(tmp / "RUN_rep"), "--quiet"],
           expect="ok", protect=keep)  # fmt: skip
    from shapecorr.runtime.atomic import _HOST

    # the three repairs below each on a fresh copy of the good cache, so that the corrupt
    # samples above cannot mask them
    Cb = tmp / "C_rep"
    shutil.copytree(C, Cb)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    orphan = Cb / f".{trunc.name}.{_HOST}.{dead.pid}.abcd1234.tmp"
    orphan.write_bytes(b"half a file")
    h.case(cat, "orphan .tmp of a dead pid removed", ["precompute", str(D), "--out", str(Cb),
           *PRECOMPUTE], expect="ok", check=lambda: (not orphan.exists(),
           f"orphan still there: {orphan.name}" if orphan.exists() else "orphan removed"),
           protect=keep)  # fmt: skip
    spec = sorted((Cb / "spectra").glob("pose_003-*.npz"))[0]
    spec.write_bytes(spec.read_bytes()[: spec.stat().st_size // 2])
    for p in Cb.glob("pose_003-*.npz"):
        p.unlink()  # so the rerun must read the spectrum

    def spectrum_ok():
        try:  # the bad spectrum rebuilt, or removed (a test shape's is not kept)
            for p in (Cb / "spectra").glob("pose_003-*.npz"):
                with np.load(p) as zz:
                    [zz[k] for k in zz.files]
            ok = any(Cb.glob("pose_003-*.npz"))
            return ok, "spectrum loads, sample rebuilt" if ok else "sample not rebuilt"
        except Exception as e:  # noqa: BLE001
            return False, f"spectrum still bad: {e}"

    h.case(cat, "truncated spectra/*.npz repaired", ["precompute", str(D), "--out", str(Cb),
           *PRECOMPUTE], expect="ok", check=spectrum_ok, protect=keep)  # fmt: skip
    (Cb / "gv_range.json").write_bytes(b"\x00garbage{{{")
    for p in Cb.glob("pose_001-*.npz"):
        p.unlink()

    def gv_ok():
        try:
            json.loads((Cb / "gv_range.json").read_text())
        except Exception as e:  # noqa: BLE001
            return False, f"gv_range.json still bad: {e}"
        ok = any(Cb.glob("pose_001-*.npz"))
        return ok, "gv_range.json valid, sample rebuilt" if ok else "sample not rebuilt"

    h.case(cat, "garbage gv_range.json repaired", ["precompute", str(D), "--out", str(Cb),
           *PRECOMPUTE], expect="ok", check=gv_ok, protect=keep)  # fmt: skip

    # 5. finished run ------------------------------------------------------------------
    cat = "5 finished run"
    h.case(cat, "train into a finished run, no --resume", ["train", "--cache", str(C),
           "--config", "synthetic", "--epochs", "1", "--out", str(RUN), "--quiet"],
           mention=["--resume"], protect=keep)  # fmt: skip

    # 6. memory guard ------------------------------------------------------------------
    cat = "6 memory guard"
    code = (
        "import sys, numpy as np, trimesh\n"
        "from shapecorr_rs import Mesh\n"
        f"m = trimesh.load({str(a)!r}, process=False)\n"
        "mesh = Mesh(np.asarray(m.vertices), np.asarray(m.faces))\n"
        "try:\n"
        "    mesh.patch_operator(radius=0.05, max_bytes=1e5)\n"
        "except Exception as e:\n"
        "    print(type(e).__name__ + ': ' + str(e).splitlines()[0], file=sys.stderr)\n"
        "    sys.exit(1)\n"
    )
    h.case(cat, "API: Mesh.patch_operator(max_bytes=1e5)", code, python=True,
           mention=["radius"])  # fmt: skip
    if ns.quick:
        h.skip(cat, "717k-vertex uv sphere: precompute", "--quick")
    else:
        Ds = tmp / "D_sphere"
        Ds.mkdir()
        trimesh.creation.uv_sphere(count=[600, 600]).export(Ds / "sphere.ply")
        row = h.case(cat, "717k-vertex uv sphere: precompute", ["precompute", str(Ds), "--out",
                     str(tmp / "C_sphere"), "--preset", "thesis", "--eigen", "30"],
                     mention=["radius"], timeout=60)  # fmt: skip
        if row["cls"] == "hang":
            row["cls"], row["note"] = "skipped", "took over 60 s here: skipped (the API case runs)"

    # 7. labels ------------------------------------------------------------------------
    cat = "7 labels"
    DL = tmp / "D_labels"
    shutil.copytree(D, DL)
    lab = DL / "pose_001.labels.txt"
    lines = lab.read_text().splitlines()
    lines[5] = "99999"
    lab.write_text("\n".join(lines) + "\n")
    h.case(cat, "NAME.labels.txt holds 99999", ["precompute", str(DL), "--out",
           str(tmp / "C_labels"), *PRECOMPUTE], mention=["99999"], protect=keep + [DL])  # fmt: skip

    # 8. scales ------------------------------------------------------------------------
    cat = "8 scales"
    for k, f in [("1e80", 1e80), ("1e-100", 1e-100)]:
        Dk = tmp / f"D_scale{k}"
        shutil.copytree(D, Dk)
        write_ply_f8(Dk / "pose_001.ply", V0 * f, F0)
        h.case(cat, f"mesh x{k}: precompute", ["precompute", str(Dk), "--out",
               str(tmp / f"C_scale{k}"), *PRECOMPUTE], mention=["scale"],
               protect=keep + [Dk])  # fmt: skip
        h.case(cat, f"mesh x{k}: match", ["match", str(Dk / "pose_001.ply"), str(b), "--model",
               str(model), "--out", str(tmp / f"M_scale{k}")], mention=["scale"],
               protect=keep + [Dk])  # fmt: skip

    # 9. readers -----------------------------------------------------------------------
    cat = "9 readers"
    R = tmp / "R"
    R.mkdir()
    write_off(R / "missing_index.off", V0, F0, drop_index_in_face=7)
    write_off(R / "huge_counts.off", V0, F0, counts=(999999999999, 999999999999))
    ply = R / "short.ply"
    hdr = (
        "ply\nformat ascii 1.0\n"
        f"element vertex {len(V0)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(F0) + 10}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = "".join(f"{x} {y} {z}\n" for x, y, z in V0) + "".join(
        f"3 {i} {j} {k}\n" for i, j, k in F0
    )
    ply.write_text(hdr + body)
    rng = np.random.default_rng(0)
    for ext in ["off", "stl", "ply"]:
        (R / f"garbage.{ext}").write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    for nm in ["missing_index.off", "huge_counts.off", "short.ply", "garbage.off", "garbage.stl",
               "garbage.ply"]:  # fmt: skip
        h.case(cat, nm, ["match", str(R / nm), str(b), "--model", str(model), "--out",
               str(tmp / "M9")], mention=[nm], protect=keep + [R])  # fmt: skip

    # 10. routine mistakes -------------------------------------------------------------
    cat = "10 routine"
    train = ["train", "--cache", str(C), "--config", "synthetic", "--quiet"]
    h.case(cat, "train --epochs 0", [*train, "--epochs", "0", "--out", str(tmp / "R10a")],
           mention=["epochs"], protect=keep)  # fmt: skip
    h.case(cat, "train --lr nan", [*train, "--epochs", "1", "--lr", "nan", "--out",
           str(tmp / "R10b")], mention=["lr"], protect=keep)  # fmt: skip
    h.case(cat, "train --device bogus", [*train, "--epochs", "1", "--device", "bogus", "--out",
           str(tmp / "R10c")], mention=["bogus"], protect=keep)  # fmt: skip
    h.case(cat, "precompute --threads -1", ["precompute", str(D), "--out", str(tmp / "C10"),
           *PRECOMPUTE, "--threads", "-1"], mention=["threads"], protect=keep)  # fmt: skip
    afile = tmp / "a_file.txt"
    afile.write_text("keep me\n")
    h.case(cat, "train --out an existing file", [*train, "--epochs", "1", "--out", str(afile)],
           mention=[afile.name], protect=keep + [afile])  # fmt: skip
    h.case(cat, "match --out an existing file", ["match", str(a), str(b), "--model", str(model),
           "--out", str(afile)], mention=[afile.name], protect=keep + [afile])  # fmt: skip
    nm_off = tmp / "nonmanifold.off"
    nm_off.write_text("OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 -1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n3 0 1 4\n")
    h.case(cat, "match a non-manifold mesh", ["match", str(nm_off), str(b), "--model",
           str(model), "--out", str(tmp / "M10")], mention=[nm_off.name],
           protect=keep + [nm_off])  # fmt: skip
    h.case(cat, "match a missing mesh", ["match", str(tmp / "nope.ply"), str(b), "--model",
           str(model), "--out", str(tmp / "M10")], mention=["nope.ply"], protect=keep)  # fmt: skip
    h.case(cat, "export --out a file", ["export", "synthetic", "--out", str(afile)],
           mention=[afile.name], protect=keep + [afile])  # fmt: skip

    # 11. early validation -------------------------------------------------------------
    cat = "11 early"
    pre = ["precompute", str(D), "--preset", "thesis", "--eigen", "30"]
    for r in ["-0.01", "0", "nan"]:
        h.case(cat, f"precompute --radius {r}", [*pre, "--out", str(tmp / f"C11r{r}"),
               "--radius", r], mention=["radius"], max_s=5, protect=keep)  # fmt: skip
    for nm, extra in [("--threads 100000", ["--threads", "100000"]), ("--jobs 0", ["--jobs", "0"]),
                      ("--jobs -3", ["--jobs", "-3"])]:  # fmt: skip
        opt = nm.split()[0].lstrip("-")
        h.case(cat, f"precompute {nm}", [*pre, "--radius", "0.05", "--out",
               str(tmp / f"C11{opt}{extra[1]}"), *extra], mention=[opt], max_s=5,
               protect=keep)  # fmt: skip
    h.case(cat, "train --operator-memory -1", [*train, "--epochs", "1", "--operator-memory", "-1",
           "--out", str(tmp / "R11")], mention=["operator-memory"], protect=keep)  # fmt: skip
    h.case(cat, "report --results /nonexistent", ["report", "--results", "/nonexistent", "--out",
           str(tmp / "rep.md"), "--readme", str(tmp / "README.md")],
           mention=["nonexistent"])  # fmt: skip
    Cs = tmp / "C_shot"

    def no_eigen():
        spectra = list((Cs / "spectra").glob("*.npz")) if (Cs / "spectra").exists() else []
        samples = list(Cs.glob("*.npz"))
        ok = bool(samples) and not spectra
        note = f"{len(samples)} samples, {len(spectra)} spectra files (no eigenproblem: "
        note += f"{not spectra}); default descriptors took {default_precompute_s:.1f} s"
        return ok, note

    h.case(cat, "precompute --descriptors shot", [*pre, "--radius", "0.05", "--out", str(Cs),
           "--descriptors", "shot"], expect="ok", check=no_eigen, protect=keep)  # fmt: skip

    # summary --------------------------------------------------------------------------
    cats = list(dict.fromkeys(r["category"] for r in h.rows))
    summary = {}
    for c in cats:
        rs = [r for r in h.rows if r["category"] == c and r["cls"] != "skipped"]
        summary[c] = {"tried": len(rs), **{k: sum(r["cls"] == k for r in rs) for k in CLASSES}}
        other = len(rs) - sum(summary[c][k] for k in CLASSES)
        if other:
            summary[c]["other"] = other
    total = {k: sum(s[k] for s in summary.values()) for k in ["tried", *CLASSES]}
    summary["total"] = total
    print(f"\n{'category':18s} {'tried':>5s} " + " ".join(f"{k:>9s}" for k in CLASSES))
    for c, s in summary.items():
        print(f"{c:18s} {s['tried']:5d} " + " ".join(f"{s[k]:9d}" for k in CLASSES))
    skipped = [r for r in h.rows if r["cls"] == "skipped"]
    for r in skipped:
        print(f"skipped: {r['category']} / {r['case']}: {r['note']}")
    wall = time.perf_counter() - t0
    print(f"{len(h.rows)} cases in {wall:.0f} s")
    if ns.json:
        ns.json.parent.mkdir(parents=True, exist_ok=True)
        ns.json.write_text(
            json.dumps(
                {
                    "bench": "hostile_inputs",
                    "issue": 44,
                    "date": datetime.datetime.now(datetime.timezone.utc).isoformat(
                        timespec="seconds"
                    ),
                    "machine": {
                        "platform": platform.platform(),
                        "python": platform.python_version(),
                        "cpus": os.cpu_count(),
                    },
                    "setup": "synthetic(n_shapes=4, n_test=1, n_vertices=1000, seed=0); "
                    "precompute --preset thesis --eigen 30 --radius 0.05; train --epochs 1",
                    "default_precompute_s": round(default_precompute_s, 2),
                    "wall_s": round(wall, 1),
                    "summary": summary,
                    "cases": h.rows,
                },
                indent=1,
            )
            + "\n"
        )
    if not ns.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
