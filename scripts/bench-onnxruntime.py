#!/usr/bin/env python3
"""onnxruntime side of the inference benchmark (the paper's Table III protocol).

1001 forward passes (the first is a warm-up), one intra-op and one inter-op thread, sequential
execution, all graph optimisations; statistics over the other 1000. Prints JSON shaped like
`tello_yaw::model::commands::BenchReport` so both runtimes can be compared in one sitting.
The input shape and the outputs are read from the ONNX file (any [1, 3, H, W] -> [1, N]
model: TrailNet's 1x1 regression, the 3-class head, the bins heads); a symbolic batch is run as
1. Not part of the test suite: `pip install onnxruntime numpy`.

usage: scripts/bench-onnxruntime.py MODEL.onnx [--runs 1001] [--threads 1] [--golden G.json]

--golden: a JSON object with `input` (NCHW values, the model's input shape) and `output` (a
number, or a list of the model's outputs); the report's `golden_abs_diff` is the largest
difference.
"""
import argparse
import json
import statistics
import sys
import time

import numpy as np
import onnxruntime as ort


def input_shape(dims):
    """[1, 3, H, W] from onnxruntime's input shape (symbolic dimensions are strings or None):
    a symbolic batch reads as 1, a symbolic channel count as 3; None if H or W is symbolic or the
    shape is not [1, 3, H, W]."""
    if len(dims) != 4:
        return None
    n, c, h, w = (d if isinstance(d, int) and d > 0 else None for d in dims)
    if n not in (1, None) or c not in (3, None) or h is None or w is None:
        return None
    return (1, 3, h, w)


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
    inp = sess.get_inputs()[0]
    name = inp.name
    shape = input_shape(inp.shape)
    if shape is None:
        print(f"input {name} has shape {inp.shape}, not [1, 3, H, W]", file=sys.stderr)
        return 2
    out = sess.get_outputs()[0]

    golden = None
    if a.golden:
        with open(a.golden) as f:
            golden = json.load(f)
        g = np.asarray(golden["input"], dtype=np.float32)
        if g.size != int(np.prod(shape)):
            print(f"golden input has {g.size} values, the model takes {shape}", file=sys.stderr)
            return 2
        x = g.reshape(shape)
    else:
        x = np.random.default_rng(7).uniform(-1, 1, shape).astype(np.float32)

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
        "input_shape": list(shape),
        "output_name": out.name,
        "output_shape": list(y.shape),
        # The first value (the regression output) as before, and the whole output.
        "output": float(y.reshape(-1)[0]),
        "outputs": [float(v) for v in y.reshape(-1)],
    }
    if golden is not None:
        want = np.asarray(golden["output"], dtype=np.float64).reshape(-1)
        got = y.reshape(-1).astype(np.float64)
        if want.size != got.size:
            print(f"golden output has {want.size} values, the model gives {got.size}", file=sys.stderr)
            return 2
        report["golden_abs_diff"] = float(np.max(np.abs(got - want)))
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
