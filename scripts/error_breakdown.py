#!/usr/bin/env python3
"""Where an estimate's |F| error sits: the breakdowns quoted in the closing notes.

Usage:
  error_breakdown.py startup RECORDING.csv EST.csv
      |F| RMSE (truth fext_*) over the whole file, its first 0.2 s and the rest.
  error_breakdown.py transitions EST_DIR NAME...
      ur5-ntnu free-motion files (reference 0, both sides tared over 20 rows), moving rows
      split into those within 0.3 s of a joint leaving rest or reversing and the rest.
      EST_DIR/NAME.csv is the estimate of DATA/ur5-ntnu/NAME.csv.
  error_breakdown.py by-reference RECORDING.csv EST.csv
      F/T file: bias and RMSE of tared |F| by the tared sensor |F| (5 N bins).
  error_breakdown.py rest-joints RECORDING.csv EST.csv
      F/T file: per joint, R of tau_ext against its least-squares fit on the tared sensor
      force (what of the pushes reaches the joint), and the mean and sd of tau_ext on the
      rows with sensor |F| < 1 N before the first row of 5 N and from it on (what the
      friction holds with no load; run the estimate with --stiction-band 0 to see it).
  error_breakdown.py chatter RECORDING.csv
      per joint, RMS of tau_ext truth minus its centred 3- and 11-sample means.
  error_breakdown.py events RECORDING.csv EST.csv
      collision events (rising edges) with |F|, UR's |F| and max |qd| there; peaks > 25 N
      per 0.5 s window.
  error_breakdown.py noise RECORDING.csv EST.csv [SKIP_S]
      after SKIP_S (default 1) s: the force error's bias and sd per axis, the RMS of its
      sample-to-sample change (fx), the fx error RMS after 5 and 20 ms moving means, and the
      |F| error RMS within 40 ms of a joint velocity reversal and elsewhere.
  error_breakdown.py after-step RECORDING.csv EST.csv T_ON
      force error vector RMS (N) in windows 0-20, 20-50, 50-100, 100-200, 200-500 and
      500-2000 ms after a load step at T_ON s.
Env: DATA [default: /work/shared/data].
"""
import csv
import math
import os
import sys

DATA = os.environ.get("DATA", "/work/shared/data")
AX = ("fx", "fy", "fz")


def rows(path):
    return list(csv.DictReader(open(path)))


def tared_norm(rs, prefix, n=20):
    tare = [sum(float(r[prefix + a]) for r in rs[:n]) / n for a in AX]
    return [math.sqrt(sum((float(r[prefix + a]) - tare[i]) ** 2 for i, a in enumerate(AX))) for r in rs]


def norm(r, prefix):
    return math.sqrt(sum(float(r[prefix + a]) ** 2 for a in AX))


def joints(header, prefix):
    """How many columns prefix1..prefixN the header has (qd_target_* is not qd_*)."""
    return sum(1 for k in header if k.startswith(prefix) and k[len(prefix):].isdigit())


def rms(v):
    return math.sqrt(sum(x * x for x in v) / len(v)) if v else float("nan")


def startup(rec, est):
    d, e = rows(rec), rows(est)
    t0 = float(d[0]["t"])
    err = [(float(a["t"]) - t0, norm(b, "fext_") - norm(a, "fext_")) for a, b in zip(d, e)]
    print(f"all {rms([x for _, x in err]):.3f} first0.2 {rms([x for t, x in err if t < 0.2]):.3f} after {rms([x for t, x in err if t >= 0.2]):.3f}")


def noise(rec, est, skip_s="1"):
    d, e = rows(rec), rows(est)
    t0, dt = float(d[0]["t"]), float(d[1]["t"]) - float(d[0]["t"])
    keep = [k for k, r in enumerate(d) if float(r["t"]) - t0 >= float(skip_s)]
    err = {a: [float(e[k]["fext_" + a]) - float(d[k]["fext_" + a]) for k in keep] for a in AX}
    parts = []
    for a in AX:
        m, sd = mean_sd(err[a])
        parts.append(f"{a} bias {m:+.3f} sd {sd:.3f}")
    x = err[AX[0]]
    step = rms([x[i] - x[i - 1] for i in range(1, len(x))])

    def moving_mean(v, w):
        out, acc = [], 0.0
        for i, y in enumerate(v):
            acc += y - (v[i - w] if i >= w else 0.0)
            out.append(acc / min(i + 1, w))
        return out

    means = " ".join(f"{ms} ms {rms(moving_mean(x, max(1, round(ms * 1e-3 / dt)))):.3f}" for ms in (5, 20))
    n = joints(d[0].keys(), "qd_")
    qd = [[float(r[f"qd_{j + 1}"]) for j in range(n)] for r in d]
    w = max(1, round(0.040 / dt))
    near = [False] * len(d)
    for k in range(1, len(d)):
        if any(qd[k - 1][j] * qd[k][j] < 0 for j in range(n)):
            for m in range(max(0, k - w), min(len(d), k + w)):
                near[m] = True
    f_err = {k: norm(e[k], "fext_") - norm(d[k], "fext_") for k in keep}
    print(f"{'; '.join(parts)}; {AX[0]} step rms {step:.4f}; {AX[0]} after moving means {means}; "
          f"|F| near a reversal {rms([v for k, v in f_err.items() if near[k]]):.3f} elsewhere {rms([v for k, v in f_err.items() if not near[k]]):.3f}")


def transitions(est_dir, names):
    for f in names:
        d, e = rows(f"{DATA}/ur5-ntnu/{f}.csv"), rows(f"{est_dir}/{f}.csv")
        n = min(len(d), len(e))
        fe = tared_norm(e[:n], "fext_")
        n_j = joints(d[0], "qd_")
        last, prev = [-1e9] * n_j, [0.0] * n_j
        ss = {True: [], False: []}
        for k in range(n):
            t = float(d[k]["t"])
            qd = [float(d[k][f"qd_{j + 1}"]) for j in range(n_j)]
            for j in range(n_j):
                if abs(qd[j]) < 0.01 or qd[j] * prev[j] < 0:
                    last[j] = t
                prev[j] = qd[j]
            if max(abs(v) for v in qd) <= 0.01:
                continue
            tr = any(abs(qd[j]) > 0.01 and t - last[j] < 0.3 for j in range(n_j))
            ss[tr].append(fe[k])
        print(f"{f:45s} moving rms {rms(ss[True] + ss[False]):.2f}; within 0.3 s of a start/reversal: {len(ss[True])} rows rms {rms(ss[True]):.2f}; steady: {len(ss[False])} rows rms {rms(ss[False]):.2f}")


def by_reference(rec, est):
    d, e = rows(rec), rows(est)
    fe, fs = tared_norm(e, "fext_"), tared_norm(d, "ft_")
    total = sum((a - b) ** 2 for a, b in zip(fe, fs))
    for lo, hi in [(0, 5), (5, 15), (15, 30), (30, 50), (50, 1e9)]:
        s = [a - b for a, b in zip(fe, fs) if lo <= b < hi]
        if s:
            print(f"sensor |F| {lo}-{hi:g} N: n {len(s)} bias {sum(s) / len(s):+.2f} rms {rms(s):.2f} share of squared error {sum(x * x for x in s) / total:.2f}")


def solve(a, b):
    """Gaussian elimination with partial pivoting: a x = b (a small, square, non-singular)."""
    n = len(b)
    m = [row[:] + [v] for row, v in zip(a, b)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        for r in range(c + 1, n):
            f = m[r][c] / m[c][c]
            for k in range(c, n + 1):
                m[r][k] -= f * m[c][k]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        x[r] = (m[r][n] - sum(m[r][k] * x[k] for k in range(r + 1, n))) / m[r][r]
    return x


def corr(a, b):
    ma, mb = sum(a) / len(a), sum(b) / len(b)
    sab = sum((x - ma) * (y - mb) for x, y in zip(a, b))
    saa, sbb = sum((x - ma) ** 2 for x in a), sum((y - mb) ** 2 for y in b)
    return sab / math.sqrt(saa * sbb) if saa > 0 and sbb > 0 else float("nan")


def mean_sd(v):
    m = sum(v) / len(v)
    return m, math.sqrt(sum((x - m) ** 2 for x in v) / len(v))


def rest_joints(rec, est):
    d, e = rows(rec), rows(est)
    n = min(len(d), len(e))
    tare = [sum(float(r["ft_" + a]) for r in d[:20]) / 20 for a in AX]
    f = [[float(r["ft_" + a]) - tare[i] for i, a in enumerate(AX)] + [1.0] for r in d[:n]]
    fs = [math.sqrt(sum(x * x for x in v[:3])) for v in f]
    first = next((k for k, v in enumerate(fs) if v >= 5.0), n)
    ata = [[sum(v[a] * v[b] for v in f) for b in range(4)] for a in range(4)]
    for j in range(1, joints(e[0], "tau_ext_") + 1):
        tau = [float(r[f"tau_ext_{j}"]) for r in e[:n]]
        c = solve(ata, [sum(v[a] * t for v, t in zip(f, tau)) for a in range(4)])
        r = corr(tau, [sum(ci * vi for ci, vi in zip(c, v)) for v in f])
        parts = []
        for name, ks in (("before", range(first)), ("from", range(first, n))):
            v = [tau[k] for k in ks if fs[k] < 1.0]
            if v:
                m, sd = mean_sd(v)
                parts.append(f"{name} first 5 N push: n {len(v)} mean {m:+.2f} sd {sd:.2f}")
            else:
                parts.append(f"{name} first 5 N push: no rows")
        print(f"joint {j}: R with the sensor force {r:.2f}; sensor |F| < 1 N " + "; ".join(parts))


def chatter(rec):
    d = rows(rec)
    n_j = joints(d[0], "tau_ext_")
    for w in (3, 11):
        out = []
        for j in range(1, n_j + 1):
            x = [float(r[f"tau_ext_{j}"]) for r in d]
            h = w // 2
            dev = [x[k] - sum(x[k - h:k + h + 1]) / w for k in range(w, len(x) - w)]
            out.append(rms(dev))
        print(f"{w}-sample centred mean: truth tau_ext chatter per joint " + " ".join(f"{v:.3f}" for v in out) + f" max {max(out):.3f}")


def events(rec, est):
    d, e = rows(rec), rows(est)
    fe, fv = tared_norm(e, "fext_"), tared_norm(d, "vendor_")
    n_j = joints(d[0], "qd_")
    prev, out = False, []
    for k, r in enumerate(e):
        c = r["collision"] == "1"
        if c and not prev:
            qd = max(abs(float(d[k][f"qd_{j + 1}"])) for j in range(n_j))
            out.append(f"{float(r['t']):.2f}(F{fe[k]:.0f},UR{fv[k]:.0f},qd{qd:.2f})")
        prev = c
    peaks = [round(max(fe[k:k + 62])) for k in range(0, len(fe), 62) if max(fe[k:k + 62]) > 25]
    print(f"events {len(out)}: {' '.join(out)}")
    print(f"peaks > 25 N per 0.5 s window: {peaks}")


def after_step(rec, est, t_on):
    d, e = rows(rec), rows(est)
    k0 = next(k for k, r in enumerate(d) if float(r["t"]) >= float(t_on) - 1e-9)
    out = []
    for a, b in ((0, 20), (20, 50), (50, 100), (100, 200), (200, 500), (500, 2000)):
        sq = [sum((float(e[k]["fext_" + x]) - float(d[k]["fext_" + x])) ** 2 for x in ("fx", "fy", "fz")) for k in range(k0 + a, min(k0 + b, len(d)))]
        out.append(f"{a}-{b} ms {math.sqrt(sum(sq) / len(sq)):.3f}")
    print("  ".join(out))


if __name__ == "__main__":
    cmd, args = sys.argv[1] if len(sys.argv) > 1 else "", sys.argv[2:]
    fns = {"startup": startup, "by-reference": by_reference, "chatter": chatter, "events": events, "after-step": after_step, "rest-joints": rest_joints, "noise": noise}
    if cmd == "transitions" and len(args) >= 2:
        transitions(args[0], args[1:])
    elif cmd in fns:
        fns[cmd](*args)
    else:
        sys.exit(__doc__)
