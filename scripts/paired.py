#!/usr/bin/env python3
"""Flight-by-flight comparison of two `sim-eval --json` reports on the same seeds.

    scripts/paired.py A.json B.json

Prints each report's success with its 95 % Wilson interval, then the flights that only A
flew, only B flew and both lost (by world seed and start), and an exact two-sided sign test
(McNemar) on the discordant pairs: how likely a split at least this uneven is if A and B were
equally good. Exits 2 if the two reports are not of the same flights.
"""
import json
import math
import sys


def wilson(k, n, z=1.96):
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def sign_test(b, c):
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


def flights(path):
    r = json.load(open(path))
    return {(row["world"], round(row["start_s_cm"], 1)): row for row in r["rows"]}


def main():
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    a, b = (flights(p) for p in sys.argv[1:])
    if a.keys() != b.keys():
        print("the reports are not of the same flights (seeds and starts differ)", file=sys.stderr)
        sys.exit(2)
    ok = lambda row: row["outcome"] == "exit" and row["bumps"] == 0
    n = len(a)
    for name, rows in (("A", a), ("B", b)):
        k = sum(ok(r) for r in rows.values())
        lo, hi = wilson(k, n)
        print(f"{name} {sys.argv[1 if name == 'A' else 2]}: {k}/{n} = {100 * k / n:.0f} % "
              f"({100 * lo:.0f}-{100 * hi:.0f})")
    only_a = sorted(key for key in a if ok(a[key]) and not ok(b[key]))
    only_b = sorted(key for key in a if ok(b[key]) and not ok(a[key]))
    both = sorted(key for key in a if not ok(a[key]) and not ok(b[key]))
    place = lambda row: row.get("crash_place") or row["outcome"]
    print(f"only A flew {len(only_a)}: " + ", ".join(f"{w} ({place(b[(w, s)])} in B)" for w, s in only_a))
    print(f"only B flew {len(only_b)}: " + ", ".join(f"{w} ({place(a[(w, s)])} in A)" for w, s in only_b))
    print(f"both lost {len(both)}: " + ", ".join(f"{w} ({place(a[(w, s)])}/{place(b[(w, s)])})" for w, s in both))
    print(f"sign test on the {len(only_a) + len(only_b)} discordant flights: p = {sign_test(len(only_a), len(only_b)):.3f}")


if __name__ == "__main__":
    main()
