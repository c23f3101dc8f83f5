#!/usr/bin/env python3
"""The common Python Tello video pipeline, timed per frame, for a side-by-side comparison with
`tello-yaw replay --json --no-model` on the same file.

PyAV decode (one thread, like libavcodec's own single-thread decode) -> frame.to_ndarray(rgb24)
-> centre square crop -> cv2.resize(INTER_AREA) to 101x101.

Needs: pip install av opencv-python-headless numpy   (not part of the test suite)
Usage: scripts/bench-video-python.py STREAM.h264
Prints one JSON object: decode (libavcodec via PyAV), to_ndarray, resize and total per frame
(p50/p99 ms) and frames per second end to end.
"""
import json
import statistics
import sys
import time

import av
import cv2
import numpy as np


def pct(xs, p):
    xs = sorted(xs)
    return xs[round((len(xs) - 1) * p)] * 1e3 if xs else None


def main(path):
    container = av.open(path, format="h264")
    stream = container.streams.video[0]
    stream.thread_type = "NONE"
    stream.codec_context.thread_count = 1
    dec, conv, rsz, tot = [], [], [], []
    t_start = time.perf_counter()
    n = 0
    for packet in container.demux(stream):
        t0 = time.perf_counter()
        frames = packet.decode()
        t1 = time.perf_counter()
        for f in frames:
            rgb = f.to_ndarray(format="rgb24")
            t2 = time.perf_counter()
            h, w, _ = rgb.shape
            s = min(w, h)
            x0, y0 = (w - s) // 2, (h - s) // 2
            small = cv2.resize(rgb[y0:y0 + s, x0:x0 + s], (101, 101), interpolation=cv2.INTER_AREA)
            _ = np.ascontiguousarray(small)
            t3 = time.perf_counter()
            dec.append(t1 - t0)
            conv.append(t2 - t1)
            rsz.append(t3 - t2)
            tot.append(t3 - t0)
            n += 1
    wall = time.perf_counter() - t_start
    out = {
        "pipeline": "pyav+to_ndarray(rgb24)+cv2.resize(INTER_AREA)",
        "av": av.__version__,
        "cv2": cv2.__version__,
        "frames": n,
        "decode_p50_ms": pct(dec, 0.5),
        "decode_p99_ms": pct(dec, 0.99),
        "to_ndarray_p50_ms": pct(conv, 0.5),
        "resize_p50_ms": pct(rsz, 0.5),
        "conversion_p50_ms": pct([a + b for a, b in zip(conv, rsz)], 0.5),
        "total_p50_ms": pct(tot, 0.5),
        "total_p99_ms": pct(tot, 0.99),
        "fps": n / wall if wall > 0 else None,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
