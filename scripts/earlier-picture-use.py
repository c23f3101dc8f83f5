#!/usr/bin/env python3
"""How much a two-picture network leans on its earlier picture.

    scripts/earlier-picture-use.py MODEL.onnx VIEWSETS_DIR

Runs the model (onnxruntime, one picture at a time) on every picture of the view sets in
VIEWSETS_DIR (sets of a geometry with `frames` 2, as `world record --arch ...-2x1s` writes them),
once as recorded and once with the earlier picture replaced by the current one, decodes each
answer as its most likely bin (25 bins over +-60 deg), and prints the share of answers that move
by more than 5 deg, the mean error inside the picture (|label| <= 35 deg) and the share of
pictures beyond the edge whose side is right, for both inputs.
"""
import glob
import json
import sys

import numpy as np
import onnxruntime as ort


def main():
    model, data = sys.argv[1], sys.argv[2]
    s = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    name = s.get_inputs()[0].name
    centres = np.linspace(-60, 60, 25)
    rows = []
    for d in sorted(glob.glob(data + "/views-*")):
        m = json.load(open(d + "/views.json"))
        g = m["geometry"]
        w, h = g["width"], g["height"]
        px = np.fromfile(d + "/views.rgb", dtype=np.uint8).reshape(-1, 2 * h, w, 3)
        x = px.astype(np.float32) / 127.5 - 1.0
        cur, past = x[:, :h], x[:, h:]

        def run(a, b):
            inp = np.concatenate([a.transpose(0, 3, 1, 2), b.transpose(0, 3, 1, 2)], 1)
            return np.concatenate([s.run(None, {name: inp[j : j + 1]})[0] for j in range(len(inp))])

        a, b = run(cur, past), run(cur, cur)
        for r, pa, pb in zip(m["records"], a, b):
            rows.append((r["bearing_deg"], centres[pa.argmax()], centres[pb.argmax()]))
    rows = np.array(rows)
    lab, pa, pb = rows[:, 0], rows[:, 1], rows[:, 2]
    beyond = np.abs(lab) > 35
    print("pictures", len(rows), "beyond the edge", int(beyond.sum()))
    print("answers moved by > 5 deg: %.1f %%" % (100 * np.mean(np.abs(pa - pb) > 5)))
    for label, p in (("as recorded", pa), ("current repeated", pb)):
        inside = np.mean(np.abs(np.clip(lab[~beyond], -60, 60) - p[~beyond]))
        side = 100 * np.mean(np.sign(p[beyond]) == np.sign(lab[beyond]))
        print(f"{label}: inside MAE {inside:.1f} deg, beyond the edge side right {side:.1f} %")


if __name__ == "__main__":
    main()
