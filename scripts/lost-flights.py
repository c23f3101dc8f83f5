#!/usr/bin/env python3
"""Where closed-loop flights go wrong: the network's side and confidence on the pictures a
flight saw, split by how the flight ended and by time before its end.

    tello-yaw sim-eval --family rooms --worlds 100 --seed 5000 --starts 1 --policy model \
        --model M --collect DIR --json > REPORT.json
    python3 scripts/lost-flights.py M DIR REPORT.json [--json]

`sim-eval --collect` keeps every 10th control step's picture with the oracle's bearing (±60°
clip); this runs the model on each (onnxruntime, the sidecar's normalisation), decodes the bins
as the flight does (probability-weighted mean of the 5 bins around the most likely; confidence
= their mass) and reports, per outcome, the share of pictures where the oracle says turn
(|bearing| >= 15°) and the network turns (>= 15°) the other way, with its confidence, over the whole
flight and over its last 10 pictures (about 3 s), and the share where it says straight on
(|predicted bearing| < 15°) though the oracle says turn.
"""
import json
import sys

import numpy as np
import onnxruntime as ort

TURN_DEG = 15.0
WINDOW = 2


def decode(p, range_deg):
    n = len(p)
    best = int(np.argmax(p))
    lo, hi = max(0, best - WINDOW), min(n - 1, best + WINDOW)
    bearings = -range_deg + 2 * range_deg * np.arange(n) / (n - 1)
    w = p[lo:hi + 1]
    return float((w * bearings[lo:hi + 1]).sum() / w.sum()), float(w.sum() / p.sum())


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    as_json = "--json" in sys.argv
    model, data, report = args
    side = json.load(open(model[: -len(".onnx")] + ".json"))
    norm = side["input"]["normalisation"]
    range_deg = side["output"].get("degrees_scale", 60.0)
    meta = json.load(open(f"{data}/views.json"))
    g = meta["geometry"]
    w, h = g["width"], g["height"]
    pix = np.fromfile(f"{data}/views.rgb", dtype=np.uint8).reshape(-1, h, w, 3)
    recs = meta["records"]
    assert len(recs) == len(pix), (len(recs), len(pix))
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    outcome = {r["world"]: r["outcome"] for r in json.load(open(report))["rows"]}
    flights = {}
    for rec, img in zip(recs, pix):
        x = (img.astype(np.float32) / norm["divisor"] - norm["offset"]).transpose(2, 0, 1)[None]
        p = sess.run(None, {name: x})[0][0]
        pb, conf = decode(np.maximum(p, 0.0), range_deg)
        flights.setdefault(rec["world"], []).append((rec["bearing_deg"], pb, conf))

    def stats(rows):
        turns = [(b, pb, c) for b, pb, c in rows if abs(b) >= TURN_DEG]
        # The other way: a turn of at least TURN_DEG to the other side (not a near-straight
        # prediction that happens to lean the other way).
        wrong = [(b, pb, c) for b, pb, c in turns if np.sign(pb) != np.sign(b) and abs(pb) >= TURN_DEG]
        straight = [t for t in turns if abs(t[1]) < TURN_DEG]
        return {
            "pictures": len(rows),
            "turn_pictures": len(turns),
            "straight_share": len(straight) / len(turns) if turns else None,
            "wrong_side_share": len(wrong) / len(turns) if turns else None,
            "wrong_side_confident_share": (
                sum(c >= 0.6 for *_, c in wrong) / len(wrong) if wrong else None
            ),
            "mean_confidence": float(np.mean([c for *_, c in rows])) if rows else None,
            "beyond_edge_share": (
                sum(abs(b) >= 35.0 for b, *_ in rows) / len(rows) if rows else None
            ),
        }

    out = {}
    for oc in sorted(set(outcome.values())):
        ws = [wd for wd in flights if outcome.get(wd) == oc]
        out[oc] = {
            "flights": len(ws),
            "whole": stats([r for wd in ws for r in flights[wd]]),
            "last_10": stats([r for wd in ws for r in flights[wd][-10:]]),
        }
    if as_json:
        print(json.dumps(out, indent=2))
        return
    for oc, v in out.items():
        for part in ("whole", "last_10"):
            s = v[part]
            fmt = lambda x: "-" if x is None else f"{100 * x:.1f} %"
            print(
                f"{oc:9} {part:7} flights {v['flights']:3}  pictures {s['pictures']:5}  "
                f"turns {s['turn_pictures']:5}  flown straight {fmt(s['straight_share'])}  "
                f"wrong side {fmt(s['wrong_side_share'])} "
                f"(of those confident {fmt(s['wrong_side_confident_share'])})  "
                f"mean confidence {s['mean_confidence']:.2f}  beyond edge {fmt(s['beyond_edge_share'])}"
            )


if __name__ == "__main__":
    main()
