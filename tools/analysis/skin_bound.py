#!/usr/bin/env python3
"""How close can a shifted skin-blob palm point get to the reference?

The skin detector reports the widest place of the hand's skin blob. The
reference (`*.hand.csv`) is MediaPipe's palm centre: the mean of the wrist and
the four knuckle (MCP) joints. This tool asks whether any correction of the
skin point could reach the skin targets of issue 9 (median <= 1.5 %, p90 <= 4 %
of the diagonal), giving the correction every advantage: the hand's true axis
(wrist -> middle knuckle) and size (its length) are taken from the landmark
network's replay of the same clip, and the shift (along, across the axis, in
palm lengths) is the best constant for that clip, found by a grid search.

Usage (plain Python 3, no packages):

    mimic replay CLIP --detector skin --out S
    mimic replay CLIP --detector landmarks --out L
    tools/analysis/skin_bound.py S/trajectory.csv L/trajectory.csv CLIP.hand.csv WIDTH HEIGHT

It prints the skin point's own error and, for the best shift by median and by
p90, the shift and the errors it leaves, in px and % of the diagonal.
"""
import csv
import math
import statistics
import sys


def rows(path):
    with open(path, newline="") as f:
        return {int(r["frame"]): r for r in csv.DictReader(f)}


def pct(values, q):
    s = sorted(values)
    k = (len(s) - 1) * q
    lo = math.floor(k)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def main():
    if len(sys.argv) != 6:
        sys.exit(__doc__)
    skin, net, ref = (rows(p) for p in sys.argv[1:4])
    diag = math.hypot(float(sys.argv[4]), float(sys.argv[5]))
    frames = []
    for f, r in ref.items():
        s, n = skin.get(f), net.get(f)
        if r["found"] != "1" or not s or not s["raw_x_px"] or not n or not n["lm0_x_px"]:
            continue
        wx, wy = float(n["lm0_x_px"]), float(n["lm0_y_px"])
        mx, my = float(n["lm9_x_px"]), float(n["lm9_y_px"])
        length = math.hypot(mx - wx, my - wy)
        if length == 0:
            continue
        ax, ay = (mx - wx) / length, (my - wy) / length
        frames.append(
            (float(s["raw_x_px"]), float(s["raw_y_px"]), ax, ay, length, float(r["cx"]), float(r["cy"]))
        )
    if not frames:
        sys.exit("no frame has a skin point, a network hand and a reference hand")

    def errors(a, b):
        return [
            math.hypot(x + (a * ax - b * ay) * l - rx, y + (a * ay + b * ax) * l - ry)
            for x, y, ax, ay, l, rx, ry in frames
        ]

    def show(label, e):
        print(
            f"{label}: median {statistics.median(e):.0f} px ({100 * statistics.median(e) / diag:.2f} %), "
            f"p90 {pct(e, 0.9):.0f} px ({100 * pct(e, 0.9) / diag:.2f} %)"
        )

    print(f"{len(frames)} frames, palm length median {statistics.median(f[4] for f in frames):.0f} px")
    show("skin point as reported", errors(0.0, 0.0))
    grid = [(a / 50, b / 50) for a in range(-25, 26) for b in range(-30, 31)]
    scored = [(statistics.median(e), pct(e, 0.9), a, b) for a, b in grid for e in [errors(a, b)]]
    for name, key in (("median", 0), ("p90", 1)):
        m, p, a, b = min(scored, key=lambda t: t[key])
        show(f"best shift by {name} (along {a:+.2f}, across {b:+.2f} palm lengths)", errors(a, b))


if __name__ == "__main__":
    main()
