#!/usr/bin/env python3
"""Compare tello-yaw's equirect -> planar views with py360convert 1.0.4 `e2p`, numerically and in time.

Not part of the test suite (needs `pip install py360convert numpy pillow`). Usage:
    python3 scripts/compare-py360convert.py [--height 2880] [--bin target/release/examples/pano_view]
It writes a smooth equirect test image, runs e2p and our `pano_view` example (built with
`cargo build --release --example pano_view`) at a few yaw/pitch/fov settings with
FocalConvention::EdgeCentres and no pre-filter (the same sampling as e2p), and prints the mean and max
absolute difference in grey levels, plus e2p's time per view.
"""
import argparse, os, subprocess, sys, tempfile, time
import numpy as np
from PIL import Image
import py360convert


def smooth(h):
    w = 2 * h
    lon = ((np.arange(w) + 0.5) / w - 0.5) * 2 * np.pi
    lat = (0.5 - (np.arange(h) + 0.5) / h) * np.pi
    lon, lat = np.meshgrid(lon, lat)
    r = 128 + 90 * np.cos(lon) * np.cos(lat)
    g = 128 + 90 * np.sin(2 * lon) * np.cos(lat)
    b = 128 + 110 * np.sin(lat)
    return np.stack([r, g, b], -1).astype(np.uint8)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--height", type=int, default=1440)
    ap.add_argument("--bin", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"),
                                                  "release/examples/pano_view"))
    a = ap.parse_args()
    img = smooth(a.height)
    tmp = tempfile.mkdtemp()
    src = os.path.join(tmp, "eq.png")
    Image.fromarray(img).save(src)
    cases = [(0, 0, 90, 101), (-30, 0, 90, 101), (150, 0, 90, 101), (179, 0, 90, 600),
             (40, 20, 90, 600), (-100, -35, 60, 300)]
    worst = 0.0
    print(f"source {2*a.height}x{a.height}")
    print("yaw  pitch fov size | mean|d| max|d| | e2p ms")
    for yaw, pitch, fov, size in cases:
        t = time.perf_counter()
        ref = py360convert.e2p(img.astype(np.float64), fov, yaw, pitch, (size, size), mode="bilinear")
        ms = (time.perf_counter() - t) * 1e3
        out = os.path.join(tmp, f"ours_{yaw}_{pitch}.png")
        subprocess.run([a.bin, src, out, str(yaw), str(pitch), str(fov), str(size), "edge-centres", "raw"],
                       check=True)
        ours = np.asarray(Image.open(out)).astype(np.float64)
        d = np.abs(ours - ref)
        worst = max(worst, d.mean())
        print(f"{yaw:4} {pitch:5} {fov:3} {size:4} | {d.mean():6.3f} {d.max():6.1f} | {ms:7.1f}")
    print(f"worst mean abs difference: {worst:.3f} grey levels")
    sys.exit(0 if worst < 2.0 else 1)


if __name__ == "__main__":
    main()
