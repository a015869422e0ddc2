"""Command line: ``mav-ahrs simulate | replay | compare | fleet | run | tune | benchmark``.

Every user error is one line on stderr (what, where, what to do) with exit code 2; no tracebacks.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
from pathlib import Path

from .core import state as L
from .errors import EXIT_INTERRUPTED, MavAhrsError
from .params import load_params
from .sim.fault_names import FAULTS

STRATEGY_ORDER = ("liwang2013", "wang2004", "munguia2011", "fixed")
STRATEGY_LABEL = {"liwang2013": "liwang2013 (AKF_III)", "wang2004": "wang2004 (AKF_I)",
                  "munguia2011": "munguia2011 (AKF_II)", "fixed": "fixed"}


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every help says its default, once: not when the text already says it, nor a default of None."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is None or action.default is argparse.SUPPRESS \
                or isinstance(action.default, bool):
            return text
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *a, **kw):
        kw.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*a, **kw)

    def error(self, message):  # one line, exit 2 (argparse's own code)
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _need(module: str, extra: str, what: str) -> None:
    """A command that needs an optional package says which, in one line, before it starts working."""
    if importlib.util.find_spec(module) is None:
        raise MavAhrsError(f"{what} needs {module}, which is not installed: pip install 'mav-ahrs[{extra}]' (from a "
                           f"clone: pip install -e '.[{extra}]')")


def _progress(enabled: bool, desc: str):
    """A tqdm progress callback taking a fraction 0..1, or None."""
    if not enabled:
        return None, lambda: None
    try:
        from tqdm import tqdm
    except ImportError:
        return None, lambda: None
    bar = tqdm(total=100, desc=desc, unit="%", leave=False, file=sys.stderr)

    def cb(frac):
        bar.n = int(frac * 100)
        bar.refresh()

    return cb, bar.close


def _load(args, strategy=None):
    p = load_params(args.params, getattr(args, "set", None) or ())
    if strategy is not None:
        p = p.replace(strategy=strategy)
    elif getattr(args, "strategy", None):
        p = p.replace(strategy=args.strategy)
    return p


def read_any(path, args, progress=None):
    """A dataflash/telemetry log (the compiled readers, or pymavlink with ``--reader pymavlink``), or a CAN log
    (.log/.asc/.blf) through python-can."""
    from .io.can import read_can_log
    from .io.formats import kind_of
    from .io.mavlog import read_log

    kind, note = kind_of(path)  # by content: a dataflash log named .log is read as dataflash, not as CAN
    if kind in ("log", "asc", "blf"):
        log = read_can_log(path, profile=args.can_profile or "dronecan", node_id=args.can_node,
                           truth_csv=args.truth, kind=kind)
    else:
        log = read_log(path, imu_instance=args.imu, mag_instance=args.mag, progress=progress,
                       reader=getattr(args, "reader", "fast"), kind=kind)
    if note:
        log.notes.insert(0, note)
    return log


def _read(args):
    from .io.mavlog import describe

    cb, close = _progress(args.progress or (sys.stderr.isatty() and not args.no_progress), "reading")
    try:
        log = read_any(args.log, args, progress=cb)
    finally:
        close()
    print(describe(log))
    return log


def _check_window(args) -> None:
    """--start / --end: finite, and start before end."""
    lo, hi = getattr(args, "start", None), getattr(args, "end", None)
    for name, v in (("--start", lo), ("--end", hi)):
        if v is not None and not math.isfinite(v):
            raise MavAhrsError(f"{name} {v}: give a time in seconds of log time")
    if lo is not None and hi is not None and lo >= hi:
        raise MavAhrsError(f"--start {lo:g} is not before --end {hi:g}: the score window would be empty")


def _score_window(args, log, whole_if_unknown: bool = False) -> tuple:
    """(start, end) of the score: --start/--end, narrowed to the log's flight (first take-off to last landing)
    with --in-flight.  A log that says nothing of its flight is an error, or with ``whole_if_unknown`` (compare over
    several logs) scored within --start/--end and said so."""
    lo, hi = args.start, args.end
    if getattr(args, "in_flight", False):
        from .io.phases import clip

        flight = clip(log.flight, lo, hi)
        if not flight:
            why = ("the log says nothing of its flight phases (no EV events, armed flag or vehicle_status)"
                   if not log.flight else "no flight inside --start/--end")
            if whole_if_unknown:
                what = "whole" if lo is None and hi is None else "within --start/--end"
                print(f"  note: --in-flight: {why}: scored {what}")
                return lo, hi
            raise MavAhrsError(f"--in-flight: {why}: give --start/--end instead")
        lo, hi = flight[0][0], flight[-1][1]
    return lo, hi


def _check_out_dir(path, what: str) -> None:
    """An output file's directory must exist (it is not created behind the user's back)."""
    if path:
        d = Path(path).parent
        if not d.exists():
            raise MavAhrsError(f"{what} {path}: directory {d} does not exist: create it or choose another path")


def _fmt(x):
    return "    nan" if not math.isfinite(x) else f"{x:7.3f}"


def cmd_simulate(args) -> int:
    from .io.can import CAN_LOG_SUFFIXES
    from .sim.logs import write_dataflash, write_tlog
    from .sim.sensors import simulate_sensors
    from .sim.trajectory import make_trajectory

    p = load_params(args.params)
    sp = p.simulation
    if args.rate is not None:
        if args.rate <= 0:
            raise MavAhrsError(f"--rate must be positive, got {args.rate}")
        sp.imu_rate_hz = float(args.rate)
        sp.mag_rate_hz = min(sp.mag_rate_hz, sp.imu_rate_hz)
    if args.duration is not None and args.duration <= 2:
        raise MavAhrsError(f"--duration must be longer than 2 s, got {args.duration}")
    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".bin", ".tlog") + CAN_LOG_SUFFIXES:
        raise MavAhrsError(f"--out {out}: give a .bin (dataflash), .tlog (telemetry) or .log/.asc/.blf (CAN) file")
    if suffix in CAN_LOG_SUFFIXES and args.format not in ("dronecan", "plain"):
        raise MavAhrsError(f"--out {out}: a CAN log needs --format dronecan or --format plain")
    if suffix not in CAN_LOG_SUFFIXES and args.format is not None:
        raise MavAhrsError(f"--format {args.format} is for CAN logs (.log/.asc/.blf); {out} is a {suffix} log")
    from .sim.faults import apply_faults, parse_faults

    faults = parse_faults(args.fault)
    traj = make_trajectory(args.scenario, args.duration, seed=args.seed, imu_rate_hz=sp.imu_rate_hz)
    sim = apply_faults(simulate_sensors(traj, sp, seed=args.seed), faults)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if suffix == ".bin":
            write_dataflash(sim, out)
        elif suffix == ".tlog":
            write_tlog(sim, out, imu_message=args.tlog_imu)
        else:
            from .sim.canlog import write_can_log

            n = write_can_log(sim, out, fmt=args.format, seed=args.seed)
            print(f"wrote {n} CAN frames ({args.format}) and the truth in {out.with_suffix('.truth.csv')}")
    except OSError as e:
        raise MavAhrsError(f"cannot write {out}: {e.strerror}: choose a writable path") from None
    rate = (sim.t_imu_s.size - 1) / max(sim.t_imu_s[-1] - sim.t_imu_s[0], 1e-9)
    with_faults = f", faults {', '.join(f'{n}@{t:g}s' for n, t in faults)}" if faults else ""
    print(f"wrote {out}: {args.scenario}, {sim.t_imu_s.size} IMU samples at {rate:.4g} Hz, "
          f"{sim.t_mag_s.size} magnetometer samples, seed {args.seed}{with_faults}")
    from .sim.fault_names import FAULT_PARAMS

    for name in sorted({n for n, _ in faults if n in FAULT_PARAMS}):
        sets = " ".join(f"--set {k}={v:g}" for k, v in FAULT_PARAMS[name].items())
        print(f"  {name}: the estimator must know the sensor's setting: replay with {sets}")
    return 0


def _print_score_line(label, s):
    if s is None or s.n == 0:
        print(f"  {label}: no overlap with the estimate")
        return
    y, pch, r = s.yaw_pitch_roll
    print(f"  {label}: RMS yaw {y:.3f}°  pitch {pch:.3f}°  roll {r:.3f}°  ({s.n} reference samples)")


def cmd_replay(args) -> int:
    from .io.sinks import write_json, write_plot
    from .pipeline import replay_log

    params = _load(args)
    _check_window(args)
    for what in ("csv", "json", "plot"):
        _check_out_dir(getattr(args, what), f"--{what}")
    outs = ([args.csv] if args.csv else []) + list(args.out or [])
    if args.out:
        from .io.table import check_out_path

        for o in args.out:
            _check_out_dir(o, "--out")
            check_out_path(o)
    if args.plot:
        from .io.sinks import check_plot_path

        check_plot_path(args.plot)
    log = _read(args)
    window = _score_window(args, log)
    cb, close = _progress(args.progress or (sys.stderr.isatty() and not args.no_progress and log.n_imu > 500_000),
                          "estimating")
    try:
        res = replay_log(log, params, window, progress=cb)
    finally:
        close()
    b = res.batch
    modes = b.mode[b.valid]
    counts = ", ".join(f"{L.MODE_NAMES[m]} {int((modes == m).sum())}"
                       for m in (L.MODE_NON_ACC, L.MODE_LOW_ACC, L.MODE_HIGH_ACC))
    print(f"strategy {params.strategy}; declination {math.degrees(res.declination_rad):.2f}° "
          f"({res.declination_source}); heading σ {res.heading_sigma()}; modes: {counts}")
    for n in res.notes:
        print(f"  note: {n}")
    st = b.stats
    print(f"  faults seen: {st['skipped_spike']} spikes skipped, {st['imu_gaps']} IMU gaps, "
          f"{st['gnss_updates']} of {st['gnss']} GNSS velocities used ({st['gnss_rejected']} rejected, "
          f"{st['gnss_distrusted']} distrust episodes), {st['mag_rejected']} compass samples rejected, "
          f"{st['recoveries']} recoveries, {st['reinit']} re-initialisations, {st['p_repairs']} P repairs, "
          f"{st['gyro_clip_bursts']} clipped-gyro bursts ({st['relevels']} re-levelled)")
    if st["gnss"] and params.options.gnss_accel:
        how = "estimated in flight" if st["gnss_latency_moves"] else "configured (options.gnss_latency_s)"
        print(f"  GNSS latency behind the IMU: {st['gnss_latency_ms']} ms, {how}")
    from .io.phases import describe

    sc = res.primary
    covers = (f"{sc.t_s[0]:.1f}-{sc.t_s[-1]:.1f} s" if sc is not None and sc.n else "nothing")
    print(f"  phases: {describe(log.flight)}; the score covers {covers}"
          + ("" if window != (None, None) or not log.flight else " (the whole log: --in-flight scores the flight)"))
    if res.vs_truth is not None:
        _print_score_line(f"vs truth ({res.vs_truth.reference})", res.vs_truth)
        if res.autopilot_vs_truth is not None:
            _print_score_line(f"autopilot ({res.log.autopilot.name}) vs truth", res.autopilot_vs_truth)
    elif res.vs_autopilot is not None:
        _print_score_line(f"vs the autopilot's estimate ({res.vs_autopilot.reference}; no truth in this log)",
                          res.vs_autopilot)
    else:
        print("  no reference attitude in this log: nothing to score against")
    if outs:
        from .io.sinks import result_table
        from .io.table import write_table

        rows = result_table(res)
        for o in outs:
            n = write_table(rows, o, ".csv" if o == args.csv else None)  # --csv is CSV whatever its name
            print(f"wrote {o} ({n} rows)")
    if args.json:
        write_json(res, args.json)
        print(f"wrote {args.json}")
    if args.plot:
        write_plot(res, args.plot, window)
        print(f"wrote {args.plot}")
    return 0


def _write_compare(table, json_path, csv_path) -> None:
    """compare's table as JSON (a list of rows) and/or CSV: log, row (strategy), reference, RMS and max roll /
    pitch / yaw (deg), reference samples."""
    import csv
    import json

    rows = []
    for log, label, ref, sc in table:
        ok = sc is not None and sc.n > 0
        rows.append({"log": log, "row": label, "reference": ref, "n_reference": int(sc.n) if ok else 0,
                     **{f"rms_{a}_deg": (float(sc.rms_deg[k]) if ok else None)
                        for k, a in enumerate(("roll", "pitch", "yaw"))},
                     **{f"max_{a}_deg": (float(sc.max_deg[k]) if ok else None)
                        for k, a in enumerate(("roll", "pitch", "yaw"))}})
    try:
        if json_path:
            Path(json_path).write_text(json.dumps(rows, indent=2) + "\n")
            print(f"wrote {json_path}")
        if csv_path:
            with open(csv_path, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["log"])
                w.writeheader()
                w.writerows(rows)
            print(f"wrote {csv_path}")
    except OSError as e:
        raise MavAhrsError(f"cannot write the compare table: {e.strerror}: choose a writable path") from None


def cmd_compare(args) -> int:
    from .pipeline import replay_log

    strategies = args.strategies.split(",") if args.strategies else list(STRATEGY_ORDER)
    for s in strategies:
        if s not in L.STRATEGIES:
            raise MavAhrsError(f"--strategies: unknown strategy '{s}' (one of {', '.join(L.STRATEGIES)})")
    peers = [p for p in (args.peers or "").split(",") if p]
    if peers:
        from .broad import check_peers

        check_peers(peers)  # a missing extra: one line, before any work
    base = load_params(args.params, args.set or ())
    _check_window(args)
    _check_out_dir(args.json, "--json")
    _check_out_dir(args.csv, "--csv")
    status = 0
    table = []  # (log, row label, reference, score) for --json / --csv
    for path in args.logs:
        try:
            log = read_any(path, args)
        except MavAhrsError as e:
            print(f"mav-ahrs: error: {e}", file=sys.stderr)
            status = e.exit_code
            continue
        rows = []
        ref_name = None
        print(f"\n{path}")
        window = _score_window(args, log, whole_if_unknown=True)
        for s in strategies:
            res = replay_log(log, base.replace(strategy=s), window)
            sc = res.primary
            ref_name = sc.reference if sc is not None else None
            rows.append((STRATEGY_LABEL[s], sc))
        if res.vs_truth is not None and res.autopilot_vs_truth is not None:
            rows.append((f"autopilot ({log.autopilot.name})", res.autopilot_vs_truth))
        if peers:
            from .peers import PEER_LABELS, peer_on_log

            for p in peers:
                rows.append((PEER_LABELS[p], peer_on_log(p, res, window)))
        kind = "truth" if res.vs_truth is not None else "autopilot estimate"
        print(f"  RMS error (deg) against the {kind} ({ref_name}), {log.n_imu} IMU samples")
        if res.notes:
            for n in res.notes:
                print(f"  note: {n}")
        print(f"  {'':24s} {'Yaw/deg':>8s} {'Pitch/deg':>10s} {'Roll/deg':>9s}")
        for label, sc in rows:
            table.append((str(path), label, ref_name, sc))
            if sc is None or sc.n == 0:
                print(f"  {label:24s} {'-':>8s} {'-':>10s} {'-':>9s}")
                continue
            y, pch, r = sc.yaw_pitch_roll
            print(f"  {label:24s} {_fmt(y):>8s} {_fmt(pch):>10s} {_fmt(r):>9s}")
    _write_compare(table, args.json, args.csv)
    return status


def cmd_run(args) -> int:
    from .live.config import load_run_config, validate
    from .live.service import run_service

    cfg = load_run_config(args.config, note=lambda s: print(f"mav-ahrs run: {s}", flush=True))
    for key in ("master", "can", "can_profile", "can_node", "system_id", "params", "target_system", "component_id",
                "imu_message", "imu_rate_hz", "attitude_rate_hz", "telemetry_rate_hz", "warn_threshold_deg",
                "warn_interval_s", "duration_s", "heartbeat_timeout_s", "signing_key_file", "signing_passphrase",
                "record", "csv", "status_interval_s", "declination_timeout_s", "signing_state", "latency_s"):
        v = getattr(args, key, None)
        if v is not None:
            setattr(cfg, key, v)
    if args.out:
        cfg.out = list(args.out)
    if args.allow_unsigned:
        cfg.allow_unsigned = True
    if args.reset_signing_state:
        cfg.reset_signing_state = True
    if args.no_fast_lane:
        cfg.fast_lane = False
    validate(cfg)
    params = load_params(cfg.params, args.set or ())
    return run_service(cfg, params)


def cmd_sim_autopilot(args) -> int:
    from .io.mavmsg import IMU_MESSAGES
    from .live.links import open_link, signing_key
    from .sim.autopilot import Faults, SimAutopilot
    from .sim.sensors import simulate_sensors
    from .sim.trajectory import make_trajectory

    supported = args.supported.split(",") if args.supported else IMU_MESSAGES
    unknown = [x for x in supported if x not in IMU_MESSAGES]
    if unknown:
        raise MavAhrsError(f"--supported: unknown IMU message {', '.join(unknown)} (one of {', '.join(IMU_MESSAGES)})")
    if not (math.isfinite(args.speed) and 0.01 <= args.speed <= 1000):
        raise MavAhrsError(f"--speed {args.speed:g}: give a pace between 0.01 and 1000 times real time")
    p = load_params(args.params)
    if args.rate:
        p.simulation.imu_rate_hz = args.rate
        p.simulation.mag_rate_hz = min(p.simulation.mag_rate_hz, args.rate)
    from .sim.faults import apply_faults, parse_faults

    sim = apply_faults(simulate_sensors(make_trajectory(args.scenario, args.duration, seed=args.seed,
                                                        imu_rate_hz=p.simulation.imu_rate_hz), p.simulation,
                                        seed=args.seed), parse_faults(args.fault))
    key = signing_key(passphrase=args.signing_passphrase or "")
    conn = open_link(args.out, "--out", 1, key, True)
    faults = Faults(silence_at_s=args.silence_at, silence_for_s=args.silence_for, reboot_at_s=args.reboot_at,
                    garbage_every=args.garbage_every, other_system_every=args.other_system_every,
                    nan_every=args.nan_every, bad_fields_every=args.bad_fields_every)
    supported = args.supported.split(",") if args.supported else IMU_MESSAGES
    ap = SimAutopilot(sim, conn, system_id=args.system_id, speed=args.speed, supported=supported, faults=faults,
                      seed=args.seed, trim_deg=(args.trim_roll, args.trim_pitch), autodec=args.autodec)
    print(f"sim-autopilot: {args.scenario}, {sim.t_imu_s.size} IMU samples at {p.simulation.imu_rate_hz:g} Hz, "
          f"{args.speed:g}x real time, to {args.out}", flush=True)
    ap.answer_params = not args.no_params
    if args.wait_gcs > 0 and not ap.wait_for_gcs(args.wait_gcs):
        print(f"sim-autopilot: no ground station within {args.wait_gcs:g} s; streaming anyway", flush=True)
    stats = ap.run()
    conn.close()
    sent = ", ".join(f"{v} {k}" for k, v in sorted(stats.sent.items()))
    print(f"sim-autopilot: done: sent {sent}; {len(stats.requests)} stream requests; {stats.reboots} reboots",
          flush=True)
    return 0


def cmd_benchmark(args) -> int:
    import json

    from .broad import check_peers, find_trials, format_table, results_json, run_benchmark

    if args.dataset != "broad":
        raise MavAhrsError(f"benchmark: unknown dataset '{args.dataset}' (supported: broad)")
    _need("h5py", "bench", "benchmark broad (BROAD's HDF5 trials)")
    peers = [p for p in (args.peers.split(",") if args.peers else []) if p]
    check_peers(peers)
    if args.limit is not None and args.limit < 1000:
        raise MavAhrsError(f"--limit {args.limit}: at least 1000 samples per trial (the alignment and BROAD's "
                           f"movement phases need them)")
    sets = {}
    for name in (args.params or ["default"]):
        p = load_params(name, args.set or ())
        if args.strategy:
            p = p.replace(strategy=args.strategy)
        label = f"mav-ahrs {Path(name).stem}" + (f" ({p.strategy})" if p.strategy != "liwang2013" else "")
        sets[label] = p
    paths = find_trials(args.dir)
    bar = None
    if not args.no_progress and sys.stderr.isatty():  # a bar's \r lines have no place in a pipe or a file
        try:
            from tqdm import tqdm

            bar = tqdm(total=len(paths), desc="trials", unit="trial", leave=False, file=sys.stderr)
        except ImportError:
            bar = None
    results = run_benchmark(paths, sets, peers, args.save_quats, jobs=args.jobs, limit=args.limit,
                            progress=(lambda r: bar.update(1)) if bar else None)
    if bar:
        bar.close()
    filters = list(sets) + peers
    print(f"BROAD: {len(results)} trials from {args.dir}; RMSE (deg) over the movement samples")
    print(format_table(results, filters))
    nan_trials = [r.trial for r in results if r.error is None and r.scores and
                  all(not math.isfinite(sc.total_deg) for sc in r.scores.values())]
    if nan_trials:
        why = (f"no movement samples in the first {args.limit} samples (BROAD scores its movement phases only): "
               f"raise --limit" if args.limit else "no movement samples with a valid reference")
        print(f"  note: nan for {', '.join(nan_trials)}: {why}")
    if args.json:
        try:
            Path(args.json).write_text(json.dumps(results_json(results, filters), indent=2) + "\n")
        except OSError as e:
            raise MavAhrsError(f"cannot write {args.json}: {e.strerror}: choose a writable path") from None
        print(f"wrote {args.json}")
    bad = [r for r in results if r.error]
    for r in bad:
        print(f"mav-ahrs: error: {r.error}", file=sys.stderr)
    return 2 if bad else 0


def cmd_tune(args) -> int:
    _need("optuna", "fleet", "tune")
    from .tune import OPTION_SPACE, SPACE, best_changes, params_yaml, search

    base = load_params(args.params, args.set or ())
    if args.strategy:
        base = base.replace(strategy=args.strategy)
    if args.budget < 1:
        raise MavAhrsError(f"--budget {args.budget}: give at least 1 trial")
    if args.out:
        out = Path(args.out)
        if out.is_dir() or not out.parent.exists():
            raise MavAhrsError(f"--out {out}: give a file in an existing directory")
    keys = list(SPACE) + (list(OPTION_SPACE) if args.options else [])

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    study, interrupted = search(args.data, base, budget=args.budget, seed=args.seed, keys=keys, jobs=args.jobs,
                                imu=args.imu, mag=args.mag, reference=args.reference,
                                window=(args.start, args.end), storage=args.storage, study_name=args.study,
                                base_name=args.params, log=log)
    best, changes = best_changes(study)
    p = base.replace(**changes)
    n_done = sum(1 for t in study.trials if t.value is not None)
    header = (f"mav-ahrs tune: best of {n_done} trials of study {study.study_name} (Optuna TPE, seed {args.seed})"
              f"{' - interrupted' if interrupted else ''} on {', '.join(map(str, args.data))}\n"
              f"cost {best:.4f} deg (BROAD: mean total RMSE; logs: mean of (roll + pitch + yaw/2)/3 RMS), in-sample "
              f"on these data")
    text = params_yaml(p, header)
    if args.out:
        try:
            Path(args.out).write_text(text)
        except OSError as e:
            raise MavAhrsError(f"cannot write {args.out}: {e.strerror}: choose a writable path") from None
        log(f"tune: wrote {args.out} (cost {best:.4f}, trial {study.best_trial.number})")
    else:
        sys.stdout.write(text)
    if interrupted:
        log("mav-ahrs: interrupted; the best set so far was kept")
        return EXIT_INTERRUPTED
    return 0


def cmd_sim_can(args) -> int:
    """Stream the simulator's IMU as CAN frames on a python-can bus, paced in real time (x --speed): a CAN IMU
    node to try ``run --can`` with, on one machine (udp_multicast crosses processes)."""
    from .io.can import open_bus
    from .sim.canlog import dronecan_messages, plain_messages
    from .sim.sensors import simulate_sensors
    from .sim.trajectory import make_trajectory

    if not (math.isfinite(args.speed) and 0.01 <= args.speed <= 1000):
        raise MavAhrsError(f"--speed {args.speed:g}: give a pace between 0.01 and 1000 times real time")
    p = load_params(args.params)
    sim = simulate_sensors(make_trajectory(args.scenario, args.duration, seed=args.seed,
                                           imu_rate_hz=p.simulation.imu_rate_hz), p.simulation, seed=args.seed)
    bus = open_bus(args.bus)
    msgs = dronecan_messages(sim, seed=args.seed) if args.format == "dronecan" else plain_messages(sim, seed=args.seed)
    import time as _time

    import can

    sent = 0
    t_wall0 = _time.monotonic()
    ts0 = None
    print(f"sim-can: {args.scenario}, {sim.t_imu_s.size} IMU samples at {p.simulation.imu_rate_hz:g} Hz as "
          f"{args.format} frames on {args.bus}, {args.speed:g}x real time", flush=True)
    try:
        for m in msgs:
            ts0 = m.timestamp if ts0 is None else ts0
            delay = t_wall0 + (m.timestamp - ts0) / args.speed - _time.monotonic()
            if delay > 0:
                _time.sleep(delay)
            try:
                bus.send(m)
            except can.CanError:
                continue
            sent += 1
    finally:
        bus.shutdown()
    print(f"sim-can: sent {sent} frames")
    return 0


def cmd_fleet(args) -> int:
    from .fleet import EVENT_COLUMNS, RESULT_COLUMNS, expand_inputs, run_fleet, total_rms, write_summary, write_table

    params = load_params(args.params, args.set or ())
    _check_window(args)
    for path, what in ((args.out, "--out"), (args.events, "--events")):
        if path and Path(path).suffix.lower() not in (".csv", ".parquet"):
            raise MavAhrsError(f"{what} {path}: give a .csv or .parquet file")
        if path and Path(path).suffix.lower() == ".parquet":
            _need("pyarrow", "fleet", f"{what} {path}")
    if args.jobs < 0:
        raise MavAhrsError(f"--jobs {args.jobs}: give 0 (one per CPU) or a positive number")
    summary = args.summary or str(Path(args.out).with_suffix(".png"))
    if summary != "none" and importlib.util.find_spec("matplotlib") is None:  # before the work, not after it
        raise MavAhrsError(f"fleet: the summary {summary} needs matplotlib: pip install 'mav-ahrs[plot]', or "
                           f"give --summary none")
    paths = expand_inputs(args.logs)
    if not paths:
        raise MavAhrsError(f"fleet: no logs ({', '.join(args.logs)}): give .bin/.tlog/CAN logs or directories")
    where = f"the Dask cluster at {args.scheduler}" if args.scheduler else \
        f"{args.jobs or os.cpu_count()} local process(es)"
    print(f"fleet: {len(paths)} logs on {where}, params {params_source(args.params)}", file=sys.stderr)
    bar = None
    if not args.no_progress and sys.stderr.isatty():
        try:
            from tqdm import tqdm

            bar = tqdm(total=len(paths), desc="fleet", unit="log", file=sys.stderr)
        except ImportError:
            bar = None

    def progress(done, total, path):
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(Path(path).name[-30:])

    try:
        rows, events = run_fleet(paths, params, jobs=args.jobs, scheduler=args.scheduler, progress=progress,
                                 threshold_deg=args.threshold, min_event_s=args.min_event, start=args.start,
                                 end=args.end, in_flight=args.in_flight)
    finally:
        if bar is not None:
            bar.close()
    write_table(rows, RESULT_COLUMNS, args.out)
    print(f"wrote {args.out} ({len(rows)} logs)")
    if args.events:
        write_table(events, EVENT_COLUMNS, args.events)
        print(f"wrote {args.events} ({len(events)} events above {args.threshold:g}° for {args.min_event:g} s)")
    if summary != "none":
        write_summary(rows, events, summary)
        print(f"wrote {summary}")
    bad = [r for r in rows if r["error"]]
    scored = [r for r in rows if not r["error"]]
    vals = sorted(total_rms(r) for r in scored)
    if vals:
        print(f"{len(scored)} scored: median RMS {vals[len(vals) // 2]:.2f}°, worst {vals[-1]:.2f}° "
              f"(roll/pitch/yaw combined); {len(events)} events")
    for r in bad:
        print(f"  {r['log']}: {r['error']}")
    return 0


def params_source(name) -> str:
    return name or "params/default.yaml"


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="mav-ahrs", description="Adaptive Kalman filter AHRS (Li & Wang 2013) for MAVLink logs "
                                               "and companion computers.")
    from . import __version__

    ap.add_argument("--version", action="version", version=f"mav-ahrs {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    def common_log(p):
        p.add_argument("--params", default=None, help="params YAML or shipped name (default: params/default.yaml)")
        p.add_argument("--set", action="append", default=None, metavar="SECTION.KEY=VALUE",
                       help="change one parameter on top of --params (repeatable), e.g. --set adaptive.k=2")
        p.add_argument("--imu", default="auto", help="IMU instance to use; a comma list (0,1) averages several, "
                                                     "sample by sample (dataflash logs); auto (default): on a "
                                                     "dataflash log the IMU(s) the autopilot's own estimator uses "
                                                     "(EKF1: 0,1 blended; EKF2/3: its primary core's), else 0")
        p.add_argument("--mag", type=int, default=0, help="magnetometer instance to use (default 0)")
        p.add_argument("--start", type=float, default=None, help="score from this log time (s)")
        p.add_argument("--end", type=float, default=None, help="score up to this log time (s)")
        p.add_argument("--in-flight", action="store_true",
                       help="score only the flight (take-off to landing, from the log's events or armed state)")
        p.add_argument("--can-profile", dest="can_profile", default=None,
                       help="CAN logs (.log/.asc/.blf): dronecan (default) or a plain-profile YAML")
        p.add_argument("--can-node", dest="can_node", type=int, default=0,
                       help="DroneCAN source node (default: the first IMU node seen)")
        p.add_argument("--truth", default=None, help="truth CSV for a CAN log (default: <log>.truth.csv)")
        p.add_argument("--reader", choices=("fast", "pymavlink"), default="fast",
                       help="log decoder: the project's compiled readers (default; resync on damage) or pymavlink's "
                            "(the reference, 30-50x slower)")

    p = sub.add_parser("simulate", help="write a simulated ArduPilot log (.bin or .tlog) with the truth inside")
    p.add_argument("--fault", action="append", default=None, metavar="NAME[@SECONDS]",
                   help="edit a fault in (repeatable or a comma list): " + ", ".join(FAULTS) + " (docs/robustness.md)")
    p.add_argument("--scenario", required=True, choices=("stationary", "low-dynamic", "high-dynamic",
                                                         "high-dynamic-ground", "multirotor"),
                   help="the simulated motion (README Simulator)")
    p.add_argument("--out", required=True, help="output FILE.bin or FILE.tlog")
    p.add_argument("--seed", type=int, default=0, help="random seed of the trajectory and the sensor errors")
    p.add_argument("--duration", type=float, default=None, help="seconds (default per scenario)")
    p.add_argument("--rate", type=float, default=None, help="IMU rate Hz (default params simulation.imu_rate_hz)")
    p.add_argument("--params", default="xsens_mti", help="params with the simulation section (default xsens_mti)")
    p.add_argument("--tlog-imu", default="HIGHRES_IMU", choices=("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2",
                                                                  "SCALED_IMU3", "RAW_IMU"),
                   help="the IMU message of a .tlog")
    p.add_argument("--format", default=None, choices=("dronecan", "plain"),
                   help="for a CAN log: DroneCAN RawIMU/MagneticFieldStrength2, or params/can_plain_example.yaml")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("replay", help="run the estimator over a .bin/.tlog and score it")
    p.add_argument("log", help="a .bin, .tlog, .ulg or CAN (.log/.asc/.blf) log")
    common_log(p)
    p.add_argument("--strategy", choices=tuple(L.STRATEGIES), default=None,
                   help="override the params' strategy (the paper's AKF_III and its rivals)")
    p.add_argument("--csv", default=None, help="write one row per IMU sample (CSV; the columns in docs/commands.md)")
    p.add_argument("--out", action="append", default=None, metavar="FILE.csv|.parquet|.arrow",
                   help="write the same rows as --csv to a CSV, Parquet or Arrow IPC file (repeatable; Parquet and "
                        "Arrow need pyarrow: the fleet extra)")
    p.add_argument("--json", default=None, help="write a JSON summary")
    p.add_argument("--plot", default=None, help="write a PNG of the angle errors (needs matplotlib)")
    p.add_argument("--progress", action="store_true", help="force the progress bar")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("run", help="the live service beside an autopilot (MAVLink in, attitude telemetry out)")
    p.add_argument("--master", default=None, help="autopilot link: udpin:HOST:PORT, udpout:..., tcp:..., "
                                                   "/dev/ttyACM0,921600 (default udpin:127.0.0.1:14550)")
    p.add_argument("--out", action="append", default=None, help="another link for the telemetry (repeatable)")
    p.add_argument("--config", default=None, help="YAML with the same settings (flags override it)")
    p.add_argument("--can", default=None, help="read the IMU from a CAN bus instead: socketcan:can0, "
                                               "slcan:/dev/ttyACM0@1000000, pcan:PCAN_USBBUS1, virtual:name")
    p.add_argument("--can-profile", dest="can_profile", default=None, help="dronecan (default) or a YAML profile")
    p.add_argument("--can-node", dest="can_node", type=int, default=None, help="DroneCAN IMU node (0 = first)")
    p.add_argument("--system-id", dest="system_id", type=int, default=None,
                   help="MAVLink system id of the telemetry with --can (default 1)")
    p.add_argument("--params", default=None, help="params YAML or shipped name (default: params/default.yaml)")
    p.add_argument("--target-system", dest="target_system", type=int, default=None,
                   help="autopilot system id to follow (default 0: the first autopilot heard)")
    p.add_argument("--component-id", dest="component_id", type=int, default=None,
                   help="our MAVLink component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER)")
    p.add_argument("--imu-message", dest="imu_message", default=None,
                   choices=("auto", "HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"),
                   help="IMU message to ask for (default auto: HIGHRES_IMU, then SCALED_IMU, then RAW_IMU)")
    p.add_argument("--imu-rate", dest="imu_rate_hz", type=float, default=None,
                   help="IMU stream rate asked for, Hz (default 50)")
    p.add_argument("--attitude-rate", dest="attitude_rate_hz", type=float, default=None,
                   help="ATTITUDE_QUATERNION rate in sensor time, Hz (default 50)")
    p.add_argument("--telemetry-rate", dest="telemetry_rate_hz", type=float, default=None,
                   help="NAMED_VALUE_FLOAT rate, Hz (default 5)")
    p.add_argument("--latency", dest="latency_s", type=float, default=None,
                   help="the longest a sample waits before it is processed, s: the service wakes once per this and "
                        "handles everything that arrived (default: one attitude period, at most 0.05; 0: wake per datagram, the "
                        "lowest latency and the most CPU); the estimates are the same")
    p.add_argument("--no-fast-lane", action="store_true",
                   help="read every packet through the per-packet path (default: the plain HIGHRES_IMU packets are "
                        "decoded and estimated in blocks, on UDP read many datagrams per system call); the estimates "
                        "are the same")
    p.add_argument("--warn-threshold", dest="warn_threshold_deg", type=float, default=None,
                   help="STATUSTEXT warning above this difference to the autopilot, deg (default 10)")
    p.add_argument("--warn-interval", dest="warn_interval_s", type=float, default=None,
                   help="at most one warning per this many seconds (default 10)")
    p.add_argument("--duration", dest="duration_s", type=float, default=None, help="stop after S seconds")
    p.add_argument("--heartbeat-timeout", dest="heartbeat_timeout_s", type=float, default=None,
                   help="give up without an autopilot heartbeat after this long, s (default 0: wait)")
    p.add_argument("--declination-timeout", dest="declination_timeout_s", type=float, default=None,
                   help="wait this long for COMPASS_DEC & co before using the params', s (default 3)")
    p.add_argument("--status-interval", dest="status_interval_s", type=float, default=None,
                   help="a status line this often, s (default 10; 0: never)")
    p.add_argument("--signing-key", dest="signing_key_file", default=None, help="32-byte key file")
    p.add_argument("--signing-passphrase", dest="signing_passphrase", default=None,
                   help="MAVLink 2 signing key as SHA-256 of this passphrase (MAVProxy's way)")
    p.add_argument("--allow-unsigned", action="store_true", help="with signing, still accept unsigned input")
    p.add_argument("--signing-state", dest="signing_state", default=None,
                   help="file keeping the last signing timestamps across restarts "
                        "(default ~/.cache/mav-ahrs/signing/<key hash>.json); an existing file must be one "
                        "mav-ahrs wrote")
    p.add_argument("--reset-signing-state", action="store_true",
                   help="start the signing state file afresh (when it is damaged or made for another key)")
    p.add_argument("--record", default=None, help="record the autopilot's messages to this .tlog")
    p.add_argument("--csv", default=None, help="write the estimates to this CSV")
    p.add_argument("--set", action="append", default=None, metavar="SECTION.KEY=VALUE",
                   help="change one parameter on top of --params (repeatable), e.g. --set adaptive.k=2")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("sim-autopilot", help="stream the simulator's IMU as ArduPilot would (for demos and tests)")
    p.add_argument("--out", required=True, help="link to the service, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--fault", action="append", default=None, metavar="NAME[@SECONDS]",
                   help="edit a sensor fault in, as simulate --fault: " + ", ".join(FAULTS))
    p.add_argument("--scenario", default="low-dynamic", choices=("stationary", "low-dynamic", "high-dynamic",
                                                                 "multirotor"),
                   help="the simulated motion")
    p.add_argument("--seed", type=int, default=0, help="random seed of the simulation")
    p.add_argument("--duration", type=float, default=None, help="seconds of simulated data (default per scenario)")
    p.add_argument("--rate", type=float, default=None, help="IMU rate Hz of the simulated sensor")
    p.add_argument("--speed", type=float, default=1.0, help="pace: this many times real time")
    p.add_argument("--params", default="xsens_mti", help="params with the simulation section")
    p.add_argument("--system-id", dest="system_id", type=int, default=1, help="its MAVLink system id")
    p.add_argument("--supported", default=None, help="comma list of IMU messages it will stream")
    p.add_argument("--signing-passphrase", default=None, help="sign its packets with the SHA-256 of this passphrase")
    p.add_argument("--silence-at", type=float, default=None, help="go silent at this sim time (s)")
    p.add_argument("--silence-for", type=float, default=5.0, help="seconds of silence after --silence-at")
    p.add_argument("--reboot-at", type=float, default=None, help="reboot at this sim time (s)")
    p.add_argument("--garbage-every", type=int, default=0,
                   help="every N IMU samples: random bytes and a bad-CRC packet (0: never)")
    p.add_argument("--other-system-every", type=int, default=0,
                   help="every N IMU samples: a packet of another system (0: never)")
    p.add_argument("--nan-every", type=int, default=0,
                   help="every N IMU samples: a HIGHRES_IMU with NaN/inf fields (0: never)")
    p.add_argument("--bad-fields-every", type=int, default=0,
                   help="every N IMU samples: ATTITUDE/PARAM_VALUE/GPS_RAW_INT with inf, NaN or absurd fields")
    p.add_argument("--trim-roll", type=float, default=0.0, help="AHRS_TRIM_X it reports, deg (board -> vehicle)")
    p.add_argument("--trim-pitch", type=float, default=0.0, help="AHRS_TRIM_Y it reports, deg")
    p.add_argument("--autodec", action="store_true",
                   help="report COMPASS_AUTODEC 1 and COMPASS_DEC 0 (the declination comes from the GPS fix)")
    p.add_argument("--no-params", action="store_true",
                   help="never answer PARAM_REQUEST_READ (the service's declination timeout path)")
    p.add_argument("--wait-gcs", type=float, default=0.0,
                   help="send only heartbeats until a ground station speaks (at most this many s), then start the "
                        "simulation's clock (0: stream at once, as a real autopilot does)")
    p.set_defaults(func=cmd_sim_autopilot)

    p = sub.add_parser("sim-can", help="a simulated CAN IMU node on a python-can bus (try run --can on one machine)")
    p.add_argument("--bus", required=True, help="python-can bus INTERFACE:CHANNEL, e.g. udp_multicast:239.74.163.2 "
                                                "(crosses processes on one machine)")
    p.add_argument("--scenario", default="low-dynamic", choices=("stationary", "low-dynamic", "high-dynamic"),
                   help="the simulated motion")
    p.add_argument("--format", default="dronecan", choices=("dronecan", "plain"),
                   help="DroneCAN RawIMU/MagneticFieldStrength2, or params/can_plain_example.yaml's frames")
    p.add_argument("--duration", type=float, default=None, help="seconds of simulated data (default per scenario)")
    p.add_argument("--speed", type=float, default=1.0, help="pace: this many times real time")
    p.add_argument("--seed", type=int, default=0, help="random seed of the simulation")
    p.add_argument("--params", default="xsens_mti", help="params with the simulation section")
    p.set_defaults(func=cmd_sim_can)

    p = sub.add_parser("benchmark", help="real-data benchmark: BROAD trials, mav-ahrs beside its peers")
    p.add_argument("dataset", choices=("broad",), help="the dataset (broad: the BROAD benchmark's .hdf5 trials)")
    p.add_argument("dir", help="a directory of BROAD .hdf5 trials (or one trial)")
    p.add_argument("--params", action="append", default=None,
                   help="params set(s) to run, each a column group (repeatable; default: params/default.yaml)")
    p.add_argument("--strategy", choices=tuple(L.STRATEGIES), default=None, help="override the params' strategy")
    p.add_argument("--peers", default="", help="comma list of peers beside mav-ahrs: vqf, vqf-offline, madgwick, "
                                               "mahony, fusion (default none)")
    p.add_argument("--json", default=None, help="write the results as JSON")
    p.add_argument("--save-quats", dest="save_quats", default=None, help="QDIR/<trial>.csv with qw,qx,qy,qz "
                                                                           "(body -> NED), a row per sample")
    p.add_argument("--jobs", type=int, default=1, help="trials in parallel processes")
    p.add_argument("--limit", type=int, default=None, help="only the first N samples of each trial")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--set", action="append", default=None, metavar="SECTION.KEY=VALUE",
                   help="change one parameter on top of --params (repeatable), e.g. --set adaptive.k=2")
    p.set_defaults(func=cmd_benchmark)

    p = sub.add_parser("tune", help="tune the adaptive/noise parameters against a reference (Optuna)")
    p.add_argument("data", nargs="+", help="BROAD trials (.hdf5) or directories of them, and/or logs with a truth; "
                                           "a log may carry its own scoring window as LOG@START:END (seconds of log "
                                           "time, e.g. log.bin@80:200; either side may be empty)")
    p.add_argument("--params", default="default", help="the base set")
    p.add_argument("--strategy", choices=tuple(L.STRATEGIES), default=None, help="override the base set's strategy")
    p.add_argument("--budget", type=int, default=200, help="trials to add to the study")
    p.add_argument("--seed", type=int, default=0, help="seed of the TPE sampler")
    p.add_argument("--options", action="store_true", help="also search the options (departures from the paper)")
    p.add_argument("--jobs", type=int, default=1, help="processes working on the study")
    p.add_argument("--imu", default="auto", help="IMU instance(s), as for compare (default auto)")
    p.add_argument("--mag", type=int, default=0, help="magnetometer instance (dataflash logs)")
    p.add_argument("--storage", default=None, help="Optuna storage to keep and resume the study: "
                                                   "sqlite:///study.db, any database URL, or journal:FILE")
    p.add_argument("--study", default=None, help="study name (default: derived from the data, base set and space,"
                                                 " so the same command resumes)")
    p.add_argument("--reference", choices=("truth", "autopilot"), default="truth",
                   help="logs: score against the truth (SIM/SIMSTATE) or the autopilot's ATT/ATTITUDE")
    p.add_argument("--start", type=float, default=None, help="logs: score from this time (s)")
    p.add_argument("--end", type=float, default=None, help="logs: score up to this time (s)")
    p.add_argument("--out", default=None, help="write the best set as a params YAML")
    p.add_argument("--set", action="append", default=None, metavar="SECTION.KEY=VALUE",
                   help="change one parameter on top of --params (repeatable), e.g. --set adaptive.k=2")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("fleet", help="evaluate many logs (local processes or a Dask cluster) into a results table")
    p.add_argument("logs", nargs="+", help="log files, directories (searched recursively) or globs")
    p.add_argument("--out", required=True, help="RESULTS.csv or RESULTS.parquet: one row per log")
    p.add_argument("--events", default=None, help="EVENTS.csv or .parquet: where mav-ahrs and the autopilot "
                                                  "disagree")
    p.add_argument("--params", default=None, help="params YAML or shipped name (default: params/default.yaml)")
    p.add_argument("--jobs", type=int, default=0, help="local processes (default: one per CPU)")
    p.add_argument("--scheduler", default=None, help="run on a Dask cluster: tcp://HOST:8786")
    p.add_argument("--start", type=float, default=None, help="score from this log time, s (each log)")
    p.add_argument("--end", type=float, default=None, help="score until this log time, s (each log)")
    p.add_argument("--in-flight", dest="in_flight", action="store_true",
                   help="score each log's flight only (first take-off to last landing; a log without flight "
                        "phases is scored whole, and its row says so: score_window)")
    p.add_argument("--threshold", type=float, default=10.0, help="event threshold on any axis, deg (default 10)")
    p.add_argument("--min-event", dest="min_event", type=float, default=1.0,
                   help="shortest event, s (default 1)")
    p.add_argument("--summary", default=None, help="summary PNG (default: RESULTS.png beside --out; 'none': "
                                                   "no plot)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--set", action="append", default=None, metavar="SECTION.KEY=VALUE",
                   help="change one parameter on top of --params (repeatable), e.g. --set adaptive.k=2")
    p.set_defaults(func=cmd_fleet)

    p = sub.add_parser("compare", help="the paper's table layout: a row per strategy, per log")
    p.add_argument("logs", nargs="+", help="logs (.bin, .tlog, .ulg, CAN); a table per log")
    common_log(p)
    p.add_argument("--strategies", default=None, help="comma list (default all four)")
    p.add_argument("--peers", default="", help="comma list of peer filters run on the log's same samples and scored "
                                             "against the same reference: vqf, vqf-offline, madgwick, mahony, fusion "
                                             "(their defaults; the bench extra)")
    p.add_argument("--json", default=None, help="write the table as JSON (a row per log and strategy)")
    p.add_argument("--csv", default=None, help="write the table as CSV")
    p.set_defaults(func=cmd_compare)
    return ap


def main(argv=None) -> int:
    """The command line, in process (the tests call it): its exit code."""
    return _dispatch(build_parser().parse_args(argv))


# one-shot commands whose outputs are written and closed when they return (``entry``)
QUICK_EXIT_COMMANDS = ("replay", "compare")


def entry() -> None:
    """The ``mav-ahrs`` command (console script, ``python -m mav_ahrs``): ``main``, then the process ends.

    After ``replay`` or ``compare`` has written and closed its outputs, the interpreter's teardown only frees what
    the ending process loses anyway — mostly numba's compiled code libraries, 0.15 s of a 1.2 s replay. So the exit
    handlers run, the standard streams are flushed, and the process ends with ``os._exit``. The other commands (a
    live service, a fleet run's workers) end the usual way."""
    args = build_parser().parse_args()
    rc = _dispatch(args)
    if args.cmd in QUICK_EXIT_COMMANDS:
        import atexit
        import logging

        atexit._run_exitfuncs()
        logging.shutdown()
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except (BrokenPipeError, ValueError):  # a reader that went away, a stream already closed
            pass
        os._exit(rc)
    sys.exit(rc)


def _dispatch(args) -> int:
    if not os.environ.get("MAV_AHRS_NUMPY_WARNINGS"):
        # a command's output is its lines and its one-line errors: numpy's floating-point warnings on damaged input
        # (every one of which the readers handle) would print before them; the library itself leaves numpy alone,
        # and the tests run it with warnings as errors
        import warnings

        import numpy as np

        np.seterr(all="ignore")
        warnings.filterwarnings("ignore", category=RuntimeWarning)  # numpy's "Mean of empty slice" and kin
    if args.cmd in ("replay", "compare", "run", "fleet", "tune", "benchmark"):
        from .core._jit import cache_is_cold

        if cache_is_cold():
            print("mav-ahrs: compiling the estimator (first run only, about a minute on 2 cores)", file=sys.stderr,
                  flush=True)
    try:
        return int(args.func(args) or 0)
    except MavAhrsError as e:
        print(f"mav-ahrs: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("mav-ahrs: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    entry()
