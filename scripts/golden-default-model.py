#!/usr/bin/env python3
"""Golden outputs of a model file computed by onnxruntime (independent of tello-yaw's runtime),
for `model::runtime` tests that pin what a shipped model predicts.

    python3 scripts/golden-default-model.py models/yaw.onnx > models/yaw.golden-outputs.json

Inputs (NCHW, the model's own input shape): all zeros (mid-grey), and the pattern
x[i] = ((i * 37) % 255) / 127.5 - 1 (the one `tello-yaw bench` uses for non-101x101 models), and
x[i] = ((i * 11 + 5) % 251) / 125.5 - 1. Needs `pip install onnxruntime numpy`.
"""
import json, sys
import numpy as np
import onnxruntime as ort


def main():
    path = sys.argv[1]
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    s = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    inp = s.get_inputs()[0]
    shape = [d if isinstance(d, int) else 1 for d in inp.shape]
    n = int(np.prod(shape))
    i = np.arange(n, dtype=np.int64)
    inputs = {
        "zeros": np.zeros(n, dtype=np.float32),
        "pattern37": (((i * 37) % 255) / 127.5 - 1).astype(np.float32),
        "pattern11": (((i * 11 + 5) % 251) / 125.5 - 1).astype(np.float32),
    }
    out = {"model": path, "runtime": f"onnxruntime {ort.__version__}", "input_shape": shape,
           "outputs": {}}
    for name, x in inputs.items():
        y = s.run(None, {inp.name: x.reshape(shape)})[0]
        out["outputs"][name] = [float(v) for v in np.asarray(y).ravel()]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
