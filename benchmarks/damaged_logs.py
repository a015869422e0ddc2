#!/usr/bin/env python3
"""Damaged logs at scale (not a test; prints figures).

    python benchmarks/damaged_logs.py [--per-kind 40] [--workers 2] [--seed 21]

Seeded mutations of the committed logs (``sitl_logs/``: a dataflash .bin, a telemetry .tlog, a DroneCAN candump
.log; plus ``../shared/data/logs`` when it is there), each replayed in a worker process with the default params:

* ``flips``: 1-50 flipped bits anywhere;      * ``zeros``: a run of 1-4096 bytes zeroed;
* ``truncate``: cut short anywhere;           * ``garbage``: 1 B-100 kB of random bytes inserted;
* ``duplicate``: a chunk written twice;       * ``delete``: a chunk missing;
* ``nonfinite``: one float field inf/-inf/NaN (dataflash); ``lines``: one garbled line per 1000 (CAN);
* ``mixed``: two or three of the above.

Printed per log and kind: cases, clean runs, one-line refusals (``LogError``), tracebacks (any other exception),
hangs (over ``--timeout`` s), outputs with a NaN or a non-unit quaternion, and the IMU samples kept (median and
worst, against the undamaged log).  Then the issue-21 targets: a log with one non-finite field keeps ≥ 99 %, a CAN
log with one bad line per 1000 keeps ≥ 99 %, a duplicated chunk adds no boot segment.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data" / "logs"
from mav_ahrs.sim.damage import KINDS, float_fields, mutate  # noqa: E402


def replay_one(path: str) -> dict:
    """Read and replay one file (in a worker): what happened, the samples kept, segments, a finite unit output."""
    import warnings

    from mav_ahrs.errors import MavAhrsError
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay_log
    from mav_ahrs.samples import segments_of

    p = Path(path)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        try:
            if p.suffix == ".log":
                from mav_ahrs.io.can import read_can_log

                log = read_can_log(p, truth_csv=p.with_name("none.csv"))
            else:
                from mav_ahrs.io.mavlog import read_log

                log = read_log(p)
            r = replay_log(log, load_params("default"))
        except MavAhrsError as e:
            return {"status": "refused", "why": str(e)[:160]}
        except Exception as e:  # noqa: BLE001 - a traceback is what is being counted
            return {"status": "traceback", "why": f"{type(e).__name__}: {e}"[:200]}
    q = r.batch.q_nb[r.batch.valid]
    ok = bool(np.isfinite(q).all() and (q.size == 0 or np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)))
    return {"status": "ok", "n_imu": log.n_imu, "segments": int(segments_of(log.t_s).max() + 1) if log.n_imu else 0,
            "finite": ok, "warnings": len(w)}


def _worker(job):
    path, _ = job
    t0 = time.perf_counter()
    out = replay_one(path)
    out["s"] = time.perf_counter() - t0
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-kind", type=int, default=40, help="damaged copies per log and mutation kind")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--timeout", type=float, default=60.0, help="a case running longer is a hang, s")
    a = ap.parse_args()
    logs = [ROOT / "sitl_logs" / n for n in ("high_dynamic.bin", "high_dynamic.tlog", "high_dynamic_dronecan.log")]
    if SHARED.is_dir():
        logs += sorted(p for p in SHARED.glob("*.bin") if p.stat().st_size < 30e6)[:2]
    rng = np.random.default_rng(a.seed)
    tmp = Path(tempfile.mkdtemp(prefix="mav-ahrs-damaged-"))
    ctx = mp.get_context("spawn")
    total = {"cases": 0, "traceback": 0, "hang": 0, "nan": 0, "refused": 0}
    print(f"# damaged logs: {a.per_kind} per log and kind, seed {a.seed}, default params, {a.workers} workers")
    print(f"{'log':28s} {'kind':10s} {'cases':>5s} {'ok':>4s} {'refused':>7s} {'trace':>5s} {'hang':>4s} "
          f"{'NaN':>3s} {'kept med':>8s} {'kept min':>8s} {'+segs':>5s}")
    targets = []
    with ctx.Pool(a.workers) as pool:
        clean = {p: pool.apply(replay_one, (str(p),)) for p in logs}
        for src in logs:
            data = src.read_bytes()
            fields = float_fields(src) if src.suffix == ".bin" else []
            n0 = clean[src]["n_imu"]
            seg0 = clean[src]["segments"]
            for kind in KINDS:
                if (kind == "nonfinite" and src.suffix != ".bin") or (kind == "lines" and src.suffix != ".log"):
                    continue
                jobs = []
                for i in range(a.per_kind):
                    f = tmp / f"{src.stem}_{kind}_{i}{src.suffix}"
                    f.write_bytes(mutate(data, kind, rng, src.suffix, fields))
                    jobs.append((str(f), kind))
                res = []
                pending = [(j, pool.apply_async(_worker, (j,))) for j in jobs]
                for j, h in pending:
                    try:
                        res.append(h.get(timeout=a.timeout))
                    except mp.TimeoutError:
                        res.append({"status": "hang"})
                for j, _ in pending:
                    Path(j[0]).unlink(missing_ok=True)
                ok = [r for r in res if r["status"] == "ok"]
                kept = np.array([r["n_imu"] / n0 for r in ok]) if ok else np.array([np.nan])
                extra = sum(max(0, r["segments"] - seg0) for r in ok)
                nan = sum(not r["finite"] for r in ok)
                c = {s: sum(r["status"] == s for r in res) for s in ("refused", "traceback", "hang")}
                total["cases"] += len(res)
                total["nan"] += nan
                for s in c:
                    total[s] += c[s]
                print(f"{src.name:28s} {kind:10s} {len(res):5d} {len(ok):4d} {c['refused']:7d} {c['traceback']:5d} "
                      f"{c['hang']:4d} {nan:3d} {np.nanmedian(kept) * 100:7.1f}% {np.nanmin(kept) * 100:7.1f}% "
                      f"{extra:5d}")
                for r in res:
                    if r["status"] in ("traceback", "refused"):
                        print(f"    {r['status']}: {r['why']}")
                if kind in ("nonfinite", "lines"):
                    targets.append((f"{src.name} {kind}: worst kept ≥ 99 %", np.nanmin(kept) >= 0.99,
                                    f"{np.nanmin(kept) * 100:.1f} %"))
                if kind == "duplicate":
                    targets.append((f"{src.name} duplicate: no extra segment", extra == 0, f"{extra} extra"))
    print(f"\n{total['cases']} damaged logs: {total['traceback']} tracebacks, {total['hang']} hangs, {total['nan']} "
          f"with a NaN or non-unit output, {total['refused']} refused in one line")
    for what, ok, fig in targets:
        print(f"  {'met ' if ok else 'NOT '} {what}: {fig}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
