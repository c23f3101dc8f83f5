#!/usr/bin/env python3
"""A world's floor plan with the poses of a collected view set on it, coloured by what the
network said there: red where the oracle says turn (|bearing| >= 15°) and the network says
straight on (< 15°), orange where it turns the other way, green otherwise. Blue: the route.

    cargo run --release --example pose_stats -- --map SEED FAMILY plan.txt
    python3 scripts/floor-plan-poses.py plan.txt MODEL COLLECTED_DIR SEED OUT.png
"""
import importlib.util
import json
import os
import struct
import sys
import zlib

import numpy as np
import onnxruntime as ort

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("lost_flights", os.path.join(HERE, "lost-flights.py"))
lost_flights = importlib.util.module_from_spec(spec)
spec.loader.exec_module(lost_flights)
CELL, S = 25.0, 6


def save_png(path, a):
    h, w, _ = a.shape
    raw = b"".join(b"\x00" + a[y].tobytes() for y in range(h))

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def main():
    plan, model, collected, seed, out = sys.argv[1:6]
    seed = int(seed)
    lines = open(plan).read().split("\n")
    w, h = map(int, lines[0].split())
    grid = lines[1 : 1 + h]
    route = [tuple(map(float, l.split())) for l in lines[1 + h :] if l.strip()]
    img = np.full((h * S, w * S, 3), 255, np.uint8)
    for j in range(h):
        for i in range(w):
            if grid[j][i] == "#":
                img[j * S : (j + 1) * S, i * S : (i + 1) * S] = 90
            elif grid[j][i] == "E":
                img[j * S : (j + 1) * S, i * S : (i + 1) * S] = [255, 230, 120]

    def px(x, y):
        return int(y / CELL * S), int(x / CELL * S)

    for x, y in route:
        r, c = px(x, y)
        img[max(0, r - 1) : r + 1, max(0, c - 1) : c + 1] = [60, 60, 255]
    side = json.load(open(model[: -len(".onnx")] + ".json"))
    norm = side["input"]["normalisation"]
    meta = json.load(open(os.path.join(collected, "views.json")))
    g = meta["geometry"]
    pix = np.fromfile(os.path.join(collected, "views.rgb"), dtype=np.uint8).reshape(-1, g["height"], g["width"], 3)
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    for rec, im in zip(meta["records"], pix):
        if rec["world"] != seed:
            continue
        x = (im.astype(np.float32) / norm["divisor"] - norm["offset"]).transpose(2, 0, 1)[None]
        pb = lost_flights.decode(np.maximum(sess.run(None, {name: x})[0][0], 0.0), side["output"].get("degrees_scale", 60.0))[0]
        b = rec["bearing_deg"]
        col = [0, 170, 0]
        if abs(b) >= 15 and abs(pb) < 15:
            col = [220, 0, 0]
        elif abs(b) >= 15 and np.sign(b) != np.sign(pb):
            col = [255, 140, 0]
        for t in range(9):  # a tick along the camera's heading
            r, c = px(rec["x"] + np.sin(np.radians(rec["yaw"])) * 3 * t, rec["y"] + np.cos(np.radians(rec["yaw"])) * 3 * t)
            if 0 <= r < h * S and 0 <= c < w * S:
                img[r, c] = col
        r, c = px(rec["x"], rec["y"])
        img[max(0, r - 1) : r + 2, max(0, c - 1) : c + 2] = col
    save_png(out, img)


if __name__ == "__main__":
    main()
