#!/usr/bin/env python3
"""Reference values for src/spline.rs from SciPy's make_smoothing_spline.

Run from anywhere (needs numpy and scipy):

    python3 tests/reference/make_spline_reference.py

and it rewrites smoothing_spline_reference.txt beside this script. The output
is deterministic for a given SciPy/NumPy pair (fixed seeds), and the versions
used are written at the top of the file.

make_smoothing_spline(x, y, w, lam) minimises

    sum_i w_i (y_i - f(x_i))^2 + lam * integral f''(u)^2 du

with the weights used as given (not squared, not normalised) and lam used as
given (no rescaling by n or by the data). Before writing anything this script
checks that claim against a dense textbook (Reinsch / Green & Silverman)
solution of that objective, so the Rust port, which implements the textbook
form, is compared like for like.

File format (parsed by hand in the Rust test, no serde):
    lines starting with '#' are comments;
    'case NAME' opens a record, 'end' closes it;
    inside, each line is 'KEY v1 v2 ...' with floats in repr (round-trip) form.
    Keys: lam (a float, or 'gcv'), t, w (optional), y (once per coordinate),
    at (evaluation times), f (once per coordinate, values at 'at'),
    scipy_lam (only for lam gcv: the lambda SciPy's GCV chose).
"""

import pathlib
import platform

import numpy as np
import scipy
from scipy.interpolate import make_smoothing_spline

OUT = pathlib.Path(__file__).with_name("smoothing_spline_reference.txt")
FPS = 30.0


def dense_reinsch(t, y, w, lam):
    """Fitted values of the natural smoothing spline, dense O(n^3) textbook form."""
    n = len(t)
    h = np.diff(t)
    q = np.zeros((n, n - 2))
    r = np.zeros((n - 2, n - 2))
    for j in range(1, n - 1):
        q[j - 1, j - 1] = 1.0 / h[j - 1]
        q[j, j - 1] = -1.0 / h[j - 1] - 1.0 / h[j]
        q[j + 1, j - 1] = 1.0 / h[j]
        r[j - 1, j - 1] = (h[j - 1] + h[j]) / 3.0
        if j < n - 2:
            r[j - 1, j] = r[j, j - 1] = h[j] / 6.0
    winv = np.diag(1.0 / w)
    gamma = np.linalg.solve(r + lam * q.T @ winv @ q, q.T @ y)
    return y - lam * winv @ q @ gamma


def uneven_times(rng, n, start=0.0, drop=0.0):
    """~30 fps timestamps with jitter; with drop > 0 some frames are missing."""
    frames = []
    f = 0
    while len(frames) < n:
        if not (drop > 0 and len(frames) > 0 and rng.random() < drop):
            frames.append(f)
        f += 1
    jitter = rng.uniform(-0.3, 0.3, size=n) / FPS
    t = start + np.asarray(frames, dtype=float) / FPS + jitter
    assert np.all(np.diff(t) > 0)
    return t


def eval_points(rng, t):
    """The knots, every midpoint, and a few random interior points."""
    mids = 0.5 * (t[1:] + t[:-1])
    extra = rng.uniform(t[0], t[-1], size=min(20, len(t)))
    return np.sort(np.concatenate([t, mids, extra]))


def fmt(values):
    return " ".join(repr(float(v)) for v in np.ravel(values))


def main():
    rng = np.random.default_rng(20240517)
    cases = []

    def add(name, t, ys, w, lams):
        at = eval_points(rng, t)
        for lam in lams:
            fs = []
            for y in ys:
                spl = make_smoothing_spline(t, y, w=w, lam=lam)
                got = spl(t)
                want = dense_reinsch(t, y, np.ones_like(t) if w is None else w, lam)
                scale = np.ptp(y)
                err = np.max(np.abs(got - want)) / scale
                assert err < 1e-7, f"{name} lam={lam}: SciPy differs from the stated objective ({err:.2e})"
                fs.append(spl(at))
            cases.append(dict(name=f"{name}_lam{lam:g}", lam=repr(float(lam)), t=t, w=w, ys=ys, at=at, fs=fs))

    # 1. noisy sine, 90 samples at ~30 fps with jittered timestamps.
    t = uneven_times(rng, 90)
    y = 100.0 * np.sin(2 * np.pi * 0.7 * t) + rng.normal(0, 5.0, size=t.size)
    lams = [1e-6, 1e-4, 1e-2, 1.0]  # light .. heavy for h ~ 1/30 s
    add("sine90", t, [y], None, lams)

    # 2. same shape with weights (e.g. detector confidences), starting at t = 12.5 s.
    t = uneven_times(rng, 60, start=12.5)
    y = 50.0 * np.sin(2 * np.pi * 1.1 * t) + rng.normal(0, 3.0, size=t.size)
    w = rng.uniform(0.2, 2.0, size=t.size)
    add("sine60_weighted", t, [y], w, lams)

    # 3. a 2-D waving path (image pixels) over 300 detections with ~15 % frames missing.
    t = uneven_times(rng, 300, drop=0.15)
    x = 320.0 + 200.0 * np.sin(2 * np.pi * 0.5 * t) + rng.normal(0, 4.0, size=t.size)
    yy = 240.0 + 80.0 * np.sin(2 * np.pi * 1.5 * t) + rng.normal(0, 4.0, size=t.size)
    add("wave300_path", t, [x, yy], None, [1e-5, 1e-3, 1e-1])

    # 4. the smallest size SciPy accepts, irregular spacing, with weights.
    t = np.array([0.0, 0.03, 0.1, 0.13, 0.2])
    y = np.array([1.0, 2.5, 1.5, 3.0, 2.0])
    w = np.array([1.0, 0.5, 2.0, 1.0, 3.0])
    add("tiny5_weighted", t, [y], w, [1e-5, 1e-3, 1e-1])

    # 5. GCV-chosen lambda. SciPy searches lam in (0, n) on a linear scale with
    # bounded Brent, so it is only trustworthy where the minimum is not tiny
    # compared with n; slow, heavily noisy data with t in seconds keeps it there.
    t = uneven_times(rng, 150) * 10.0  # a slow movement: ~3 samples per second
    y = 30.0 * np.sin(2 * np.pi * 0.05 * t) + rng.normal(0, 6.0, size=t.size)
    spl = make_smoothing_spline(t, y)
    # SciPy does not return the lambda it chose: record it from its optimiser
    scipy_lam = _gcv_lambda(t, y)
    np.testing.assert_allclose(make_smoothing_spline(t, y, lam=scipy_lam)(t), spl(t), rtol=0, atol=1e-9 * np.ptp(y))
    at = eval_points(rng, t)
    cases.append(dict(name="gcv150", lam="gcv", t=t, w=None, ys=[y], at=at, fs=[spl(at)], scipy_lam=scipy_lam))

    lines = [
        "# SciPy make_smoothing_spline reference values for src/spline.rs",
        "# generated by tests/reference/make_spline_reference.py (do not edit by hand)",
        f"# scipy {scipy.__version__}",
        f"# numpy {np.__version__}",
        f"# python {platform.python_version()}",
    ]
    for c in cases:
        lines.append(f"case {c['name']}")
        lines.append(f"lam {c['lam']}")
        if "scipy_lam" in c:
            lines.append(f"scipy_lam {c['scipy_lam']!r}")
        lines.append(f"t {fmt(c['t'])}")
        if c["w"] is not None:
            lines.append(f"w {fmt(c['w'])}")
        for y in c["ys"]:
            lines.append(f"y {fmt(y)}")
        lines.append(f"at {fmt(c['at'])}")
        for f in c["fs"]:
            lines.append(f"f {fmt(f)}")
        lines.append("end")
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {len(cases)} cases to {OUT}")


def _gcv_lambda(t, y):
    """The lambda make_smoothing_spline(t, y) picks, found by calling it on a
    shadowed minimize_scalar that records the optimiser's answer."""
    import scipy.interpolate._bsplines as bs

    seen = {}
    original = bs.minimize_scalar

    def spy(*args, **kwargs):
        res = original(*args, **kwargs)
        seen["lam"] = float(res.x)
        return res

    bs.minimize_scalar = spy
    try:
        make_smoothing_spline(t, y)
    finally:
        bs.minimize_scalar = original
    return seen["lam"]


if __name__ == "__main__":
    main()
