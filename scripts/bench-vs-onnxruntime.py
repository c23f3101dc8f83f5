#!/usr/bin/env python3
"""Inference time of `tello-yaw bench` against onnxruntime (1 thread), interleaved in one sitting.

Each round runs `tello-yaw bench --json --model M --runs N` and then
`scripts/bench-onnxruntime.py M --runs N`, each pinned to one core (`taskset -c CORE`), once per
ISA asked for: `native` (the CPU as it is) and/or `avx2` (the CPU with AVX-512 hidden from
CPUID for both processes, by `scripts/avx2-only.c` built with gcc and preloaded: how both
runtimes run on an AVX2-only machine, measured on an AVX-512 one). Prints each round, then per
ISA the medians of the per-round p50s and minima and the medians of the per-round ratios
(tello-yaw / onnxruntime): the shared machines here move by up to 2x between rounds, so the
ratios of the same round are the figure to quote.

usage: scripts/bench-vs-onnxruntime.py [--model models/yaw.onnx] [--rounds 16] [--runs 1001]
           [--isa native,avx2] [--core 1] [--bin target/release/tello-yaw] [--json]
Needs: pip install onnxruntime numpy; gcc for `avx2`. Not part of the test suite.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def build_preload(tmp):
    so = os.path.join(tmp, "avx2-only.so")
    subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", so,
                    os.path.join(HERE, "avx2-only.c")], check=True)
    return so


def timed(cmd, core, preload):
    env = dict(os.environ)
    if preload:
        env["LD_PRELOAD"] = preload
    out = subprocess.run(["taskset", "-c", str(core)] + cmd, capture_output=True, text=True,
                         env=env, cwd=ROOT)
    if out.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed: {out.stderr.strip()[-500:]}")
    if "CPUID faulting is not available" in out.stderr:
        sys.exit("this machine cannot hide AVX-512 (no CPUID faulting): use --isa native")
    d = json.loads(out.stdout)
    d = d.get("inference", d)
    return {"p50_ms": d["p50_ms"], "min_ms": d["min_ms"]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="models/yaw.onnx")
    ap.add_argument("--rounds", type=int, default=16)
    ap.add_argument("--runs", type=int, default=1001)
    ap.add_argument("--isa", default="native,avx2")
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--bin", default="target/release/tello-yaw")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    isas = [i for i in a.isa.split(",") if i]
    if not isas or any(i not in ("native", "avx2") for i in isas) or a.rounds < 1 or a.runs < 2:
        sys.exit("--isa takes native and/or avx2; --rounds >= 1; --runs >= 2")
    ours = [a.bin, "bench", "--json", "--model", a.model, "--runs", str(a.runs)]
    ort = [sys.executable, os.path.join(HERE, "bench-onnxruntime.py"), a.model,
           "--runs", str(a.runs)]
    with tempfile.TemporaryDirectory() as tmp:
        preload = build_preload(tmp) if "avx2" in isas else None
        rounds = {i: [] for i in isas}
        for r in range(a.rounds):
            for isa in isas:
                pre = preload if isa == "avx2" else None
                t, o = timed(ours, a.core, pre), timed(ort, a.core, pre)
                rounds[isa].append((t, o))
                if not a.json:
                    print(f"round {r:2} {isa:6} tello-yaw p50 {t['p50_ms']:.3f} min {t['min_ms']:.3f}"
                          f"  onnxruntime p50 {o['p50_ms']:.3f} min {o['min_ms']:.3f} ms", flush=True)
    med = statistics.median
    report = {"model": a.model, "rounds": a.rounds, "runs": a.runs, "isa": {}}
    for isa, rows in rounds.items():
        s = {}
        for k in ("p50_ms", "min_ms"):
            s[f"tello_yaw_{k}"] = med(t[k] for t, _ in rows)
            s[f"onnxruntime_{k}"] = med(o[k] for _, o in rows)
            s[f"ratio_{k[:-3]}"] = med(t[k] / o[k] for t, o in rows)
        report["isa"][isa] = s
        if not a.json:
            print(f"{isa:6} medians: tello-yaw p50 {s['tello_yaw_p50_ms']:.3f} min "
                  f"{s['tello_yaw_min_ms']:.3f}, onnxruntime p50 {s['onnxruntime_p50_ms']:.3f} min "
                  f"{s['onnxruntime_min_ms']:.3f} ms; per-round ratios p50 {s['ratio_p50']:.3f}x, "
                  f"min {s['ratio_min']:.3f}x")
    if a.json:
        print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
