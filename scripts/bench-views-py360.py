#!/usr/bin/env python3
"""360° view extraction, side by side: py360convert `e2p` against tello-yaw's `pano_bench`.

Not part of the test suite (needs `pip install py360convert numpy`). Usage:
    cargo build --release --example pano_bench
    taskset -c 0 python3 scripts/bench-views-py360.py [--rounds 3] [--views 5]
Both on one core, in interleaved rounds in this one process tree: e2p on a 5760x2880 uint8 frame
(90° FOV, level, bilinear) at 101x101 and 600x600, then `pano_bench` (ours, JSON). Prints the
medians of each and the speed-ups (ours incl. the pyramid's share over 20 views per frame).
"""
import argparse, json, os, statistics, subprocess, time
import numpy as np
import py360convert


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--views", type=int, default=5)
    ap.add_argument("--bin", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"),
                                                  "release/examples/pano_bench"))
    a = ap.parse_args()
    rng = np.random.default_rng(1)
    # A smooth-ish frame; e2p's time does not depend on the content.
    img = (rng.random((2880, 5760, 3)) * 255).astype(np.uint8)
    e2p = {101: [], 600: []}
    ours = {101: [], 600: []}
    for r in range(a.rounds):
        for size in (101, 600):
            for i in range(a.views):
                t = time.perf_counter()
                py360convert.e2p(img, 90, -60 + 24 * i, 0, (size, size), mode="bilinear")
                e2p[size].append((time.perf_counter() - t) * 1e3)
        rep = json.loads(subprocess.run([a.bin], check=True, capture_output=True, text=True).stdout)
        for c in rep["cases"]:
            amortised = 1e3 / c["views_per_s_amortised"]
            ours[c["size"]].append((c["view_ms"], c["pyramid_ms"], amortised))
    out = {}
    for size in (101, 600):
        e = statistics.median(e2p[size])
        v = statistics.median(x[0] for x in ours[size])
        p = statistics.median(x[1] for x in ours[size])
        m = statistics.median(x[2] for x in ours[size])
        out[size] = dict(e2p_ms=e, ours_view_ms=v, ours_pyramid_ms=p, ours_amortised_ms=m,
                         speedup=e / m, speedup_view_only=e / v)
        print(f"{size}x{size}: e2p {e:.1f} ms | ours view {v:.3f} ms + pyramid {p:.1f} ms/20 = "
              f"{m:.3f} ms -> {e / m:.1f}x ({e / v:.1f}x view only)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
