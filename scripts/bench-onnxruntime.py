#!/usr/bin/env python3
"""onnxruntime side of the inference benchmark (the paper's Table III protocol).

1001 forward passes (the first is a warm-up), one intra-op and one inter-op thread, sequential
execution, all graph optimisations; statistics over the other 1000. Prints JSON shaped like
`tello_yaw::model::commands::BenchReport` so both runtimes can be compared in one sitting.
Not part of the test suite: `pip install onnxruntime numpy`.

usage: scripts/bench-onnxruntime.py MODEL.onnx [--runs 1001] [--threads 1] [--golden G.json]
"""
import argparse
import json
import statistics
import sys
import time

import numpy as np
import onnxruntime as ort


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("--runs", type=int, default=1001)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--golden", help="golden pair JSON: also check the output against it")
    a = ap.parse_args()
    if a.runs < 2:
        print("need at least 2 runs", file=sys.stderr)
        return 2

    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(a.model, so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name

    golden = None
    if a.golden:
        with open(a.golden) as f:
            golden = json.load(f)
        x = np.asarray(golden["input"], dtype=np.float32).reshape(1, 3, 101, 101)
    else:
        x = np.random.default_rng(7).uniform(-1, 1, (1, 3, 101, 101)).astype(np.float32)

    ms = []
    y = None
    for _ in range(a.runs):
        t = time.perf_counter()
        y = sess.run(None, {name: x})[0]
        ms.append((time.perf_counter() - t) * 1e3)
    warm = ms.pop(0)
    s = sorted(ms)
    mean = statistics.fmean(ms)
    pct = lambda p: s[round((len(s) - 1) * p)]
    report = {
        "runtime": f"onnxruntime {ort.__version__}",
        "model": a.model,
        "runs": a.runs,
        "warmup_ms": warm,
        "mean_ms": mean,
        "p50_ms": pct(0.5),
        "p99_ms": pct(0.99),
        "min_ms": s[0],
        "hz": 1e3 / mean,
        "threads": a.threads,
        "output": float(y.reshape(-1)[0]),
    }
    if golden is not None:
        report["golden_abs_diff"] = abs(report["output"] - golden["output"])
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
