#!/usr/bin/env python3
"""What svr's R on the public Panda files means (the numbers of the closing notes).

Usage:
  svr_check.py per-recording EST_DIR
      Per recording, R of the estimate against tau_ext on joints 2, 4, 6 over each file's
      last 30 % (the tail `wrenchflow train svr` holds out by default). EST_DIR/NAME.csv is
      `wrenchflow estimate --estimator svr --model M` of DATA/sim-panda/NAME.csv.
  svr_check.py knn
      A model-free check on svr's three inputs (e, e_k - e_{k-1}, qd) per joint: k-NN
      (k = 25, standardised inputs) trained on the first 70 % of every file, R on the
      tails pooled and per file, and leave-one-file-out.
Env: DATA [default: /work/shared/data]. Needs numpy.
"""
import glob
import os
import sys

import numpy as np

DATA = os.environ.get("DATA", "/work/shared/data")
FILES = sorted(glob.glob(f"{DATA}/sim-panda/*.csv"))


def load(path):
    return np.genfromtxt(path, delimiter=",", names=True)


def per_recording(est_dir):
    for f in FILES:
        name = os.path.basename(f)[:-4]
        d, e = load(f), load(f"{est_dir}/{name}.csv")
        cut = int(0.7 * len(d))
        out = []
        for j in (2, 4, 6):
            t, p = d[f"tau_ext_{j}"][cut:], e[f"tau_ext_{j}"][cut:]
            r = np.corrcoef(t, p)[0, 1] if t.std() > 1e-3 else float("nan")
            out.append(f"j{j} R {r:.3f} (sd {t.std():.2f})")
        print(f"{name:18s}", "  ".join(out))


def features(d, j):
    e = d[f"q_target_{j}"] - d[f"q_{j}"]
    return np.stack([e, np.concatenate([[0.0], np.diff(e)]), d[f"qd_{j}"]], 1), d[f"tau_ext_{j}"]


def knn(query, ref, ref_y, k=25):
    out = np.empty(len(query))
    for a in range(0, len(query), 1000):
        dd = ((query[a:a + 1000, None, :] - ref[None]) ** 2).sum(-1)
        out[a:a + 1000] = ref_y[np.argpartition(dd, k, axis=1)[:, :k]].mean(1)
    return out


def knn_check():
    rng = np.random.default_rng(0)
    data = [load(f) for f in FILES]
    for j in range(1, 8):
        parts = [features(d, j) for d in data]
        cuts = [int(0.7 * len(y)) for _, y in parts]
        x_tr = np.concatenate([x[:c] for (x, _), c in zip(parts, cuts)])
        y_tr = np.concatenate([y[:c] for (_, y), c in zip(parts, cuts)])
        if y_tr.std() < 1e-3:
            continue
        m, s = x_tr.mean(0), x_tr.std(0)
        idx = rng.choice(len(y_tr), 12000, replace=False)
        ref, ref_y = (x_tr[idx] - m) / s, y_tr[idx]
        preds, truths = [], []
        for (x, y), c in zip(parts, cuts):
            sel = c + rng.choice(len(y) - c, min(1500, len(y) - c), replace=False)
            preds.append(knn((x[sel] - m) / s, ref, ref_y))
            truths.append(y[sel])
        pooled = np.corrcoef(np.concatenate(preds), np.concatenate(truths))[0, 1]
        per_file = np.mean([np.corrcoef(p, t)[0, 1] for p, t in zip(preds, truths) if t.std() > 1e-3])
        lofo = []
        for k, (x, y) in enumerate(parts):
            if y.std() < 1e-3:
                continue
            others = [parts[i] for i in range(len(parts)) if i != k]
            xo = np.concatenate([o[0] for o in others])
            yo = np.concatenate([o[1] for o in others])
            io = rng.choice(len(yo), 12000, replace=False)
            mo, so = xo.mean(0), xo.std(0)
            sel = rng.choice(len(y), min(2000, len(y)), replace=False)
            p = knn((x[sel] - mo) / so, (xo[io] - mo) / so, yo[io])
            lofo.append(np.corrcoef(p, y[sel])[0, 1])
        print(f"joint {j}: tail split R pooled {pooled:.3f}, per-file mean {per_file:.3f}; leave-one-file-out mean {np.mean(lofo):.3f}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "per-recording":
        per_recording(sys.argv[2])
    elif len(sys.argv) == 2 and sys.argv[1] == "knn":
        knn_check()
    else:
        sys.exit(__doc__)
