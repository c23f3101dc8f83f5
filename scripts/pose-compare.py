#!/usr/bin/env python3
"""The network's answers at the same poses in two view sets (collected in closed loop and
recorded), to tell a difference of pictures from a difference of poses.

    python3 scripts/pose-compare.py MODEL COLLECTED_DIR RECORDED_DIR [RECORDED_DIR...]

Each RECORDED_DIR is a view set (`views-F-S`) or a directory of them. For every collected
picture where the oracle says turn (|bearing| >= 15°), the recorded picture of the same world
nearest in pose (distance in cm + 2 x yaw difference in degrees) is its pair; pairs within
10 cm / 5°, 20 cm / 8° and 40 cm / 15° are reported with the share of each side's pictures the
network calls straight on (|predicted bearing| < 15°). The model runs through onnxruntime and
its bins are decoded as the flight does (scripts/lost-flights.py).
"""
import glob
import importlib.util
import json
import os
import sys

import numpy as np
import onnxruntime as ort

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("lost_flights", os.path.join(HERE, "lost-flights.py"))
lost_flights = importlib.util.module_from_spec(spec)
spec.loader.exec_module(lost_flights)


def sets_in(d):
    if os.path.exists(os.path.join(d, "views.json")):
        return [d]
    return sorted(os.path.dirname(p) for p in glob.glob(os.path.join(d, "*", "views.json")))


def predict(sess, side, d):
    norm = side["input"]["normalisation"]
    range_deg = side["output"].get("degrees_scale", 60.0)
    meta = json.load(open(os.path.join(d, "views.json")))
    g = meta["geometry"]
    pix = np.fromfile(os.path.join(d, "views.rgb"), dtype=np.uint8).reshape(-1, g["height"], g["width"], 3)
    name = sess.get_inputs()[0].name
    out = []
    for img in pix:
        x = (img.astype(np.float32) / norm["divisor"] - norm["offset"]).transpose(2, 0, 1)[None]
        p = sess.run(None, {name: x})[0][0]
        out.append(lost_flights.decode(np.maximum(p, 0.0), range_deg)[0])
    recs = [(r["world"], r["x"], r["y"], r["yaw"], r["bearing_deg"]) for r in meta["records"]]
    return np.array(recs, dtype=np.float64), np.array(out)


def main():
    model, collected, *recorded = sys.argv[1:]
    side = json.load(open(model[: -len(".onnx")] + ".json"))
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    c, cp = predict(sess, side, collected)
    parts = [predict(sess, side, d) for r in recorded for d in sets_in(r)]
    t = np.concatenate([p[0] for p in parts])
    tp = np.concatenate([p[1] for p in parts])
    pairs = []
    for rec, pb in zip(c, cp):
        if abs(rec[4]) < 15:
            continue
        m = np.nonzero(t[:, 0] == rec[0])[0]
        if len(m) == 0:
            continue
        dp = np.hypot(t[m, 1] - rec[1], t[m, 2] - rec[2])
        dy = np.abs((t[m, 3] - rec[3] + 180) % 360 - 180)
        k = np.argmin(dp + 2 * dy)
        pairs.append((dp[k], dy[k], abs(pb) < 15, abs(tp[m[k]]) < 15))
    p = np.array(pairs, dtype=np.float64).reshape(-1, 4)
    print(f"{len(p)} collected turn pictures in worlds the recorded sets cover")
    for lim_p, lim_y in [(10, 5), (20, 8), (40, 15)]:
        q = p[(p[:, 0] < lim_p) & (p[:, 1] < lim_y)]
        if len(q) == 0:
            continue
        print(
            f"pose within {lim_p} cm and {lim_y} deg: {len(q)} pairs; called straight on: "
            f"collected {100 * q[:, 2].mean():.0f} %, recorded {100 * q[:, 3].mean():.0f} %"
        )


if __name__ == "__main__":
    main()
