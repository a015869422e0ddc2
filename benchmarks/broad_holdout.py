#!/usr/bin/env python3
"""Leave-one-out check of the BROAD result: for each trial, tune on the other trials only, score on it.

    python benchmarks/broad_holdout.py ../shared/data/broad [--budget 300] [--jobs 2] [--seed 0]
        [--fix options.mag_reject=true --fix options.mag_new_field_s=120 ...] [--only 34]

The search is `mav-ahrs tune`'s (Optuna TPE over SPACE + OPTION_SPACE), from the
dataclass defaults (declination 0: BROAD is referenced to magnetic north), so no fold has seen its held-out trial,
not even through a base set.  Prints per trial: the held-out total RMSE of the set tuned without it, that set's
in-sample cost on the other trials, and VQF 9D at its defaults on the same trial; then the means.  ``--fix KEY=V``
holds a key at a value chosen beforehand (taken out of the search); ``--only`` runs the folds whose trial name
contains the text.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mav_ahrs.broad import broad_rmse, find_trials, load_trial, run_mav_ahrs, run_peer  # noqa: E402
from mav_ahrs.params import Params  # noqa: E402
from mav_ahrs.tune import OPTION_SPACE, SPACE, best_changes, search  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--budget", type=int, default=300)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fix", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--only", default=None)
    a = ap.parse_args()
    files = find_trials(Path(a.data))
    import yaml

    fixed = {}
    for item in a.fix:
        key, _, text = item.partition("=")
        fixed[key] = yaml.safe_load(text)
    base = Params().replace(**fixed)
    keys = [k for k in list(SPACE) + [k for k in OPTION_SPACE if not k.startswith("options.gnss")]  # no GNSS
            if k not in fixed]
    rows = []
    print(f"{'held-out trial':36s} {'held-out':>9s} {'train':>7s} {'vqf':>7s}")
    for f in files:
        if a.only and a.only not in f.stem:
            continue
        train = [str(g) for g in files if g != f]
        study, _ = search(train, base, budget=a.budget, seed=a.seed, keys=keys, jobs=a.jobs)
        best, changes = best_changes(study)
        tr = load_trial(f)
        ours = broad_rmse(run_mav_ahrs(tr, base.replace(**changes)), tr).total_deg
        vqf = broad_rmse(run_peer("vqf", tr), tr).total_deg
        rows.append((ours, best, vqf))
        print(f"{f.stem:36s} {ours:9.2f} {best:7.2f} {vqf:7.2f}", flush=True)
    m = np.mean(rows, axis=0)
    print(f"{'mean':36s} {m[0]:9.2f} {m[1]:7.2f} {m[2]:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
