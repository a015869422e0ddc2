#!/usr/bin/env bash
# The slim runtime, checked (issue 23; .ci/run calls it): build the wheel, install it WITHOUT extras into a fresh
# venv, check that none of the research stack came with it, replay a shipped log, and run the live service against
# the simulated autopilot on 127.0.0.1 for a few seconds.  Bounded: every step has a timeout; the whole check
# stops itself (about 60-90 s here, most of it pip and the kernel's first compile).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
command -v "$PY" >/dev/null 2>&1 || PY=python3
T=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$T"' EXIT
start=$(date +%s)
step() { echo "slim install check: $1 ($(( $(date +%s) - start )) s)"; }

step "building the wheel"
timeout 120 "$PY" -m pip wheel --quiet --disable-pip-version-check --no-deps -w "$T/wheel" . >/dev/null
step "a fresh venv with the wheel, no extras"
# a venv without its own pip, installed into by this pip (pip >= 22.3: --python): ensurepip's copy of pip was 7 s
# here; an older pip gets the venv's own
timeout 30 "$PY" -m venv --without-pip "$T/venv"
V="$T/venv/bin"
if "$PY" -m pip --python "$V/python" --version >/dev/null 2>&1; then
    PIP=("$PY" -m pip --python "$V/python")
else
    timeout 60 "$V/python" -m ensurepip --quiet >/dev/null
    PIP=("$V/python" -m pip)
fi
# --no-compile: pip's byte-compiling of every installed module (numpy, numba, pymavlink's dialects) was 20 of its
# 29 s here; what the commands import is compiled when they import it
timeout 240 "${PIP[@]}" install --quiet --disable-pip-version-check --no-compile "$T"/wheel/mav_ahrs-*.whl \
    >"$T/pip.txt" 2>&1 || { cat "$T/pip.txt"; echo "slim install check: pip could not install the wheel"; exit 1; }
"$V/python" - <<'EOF'
import importlib.util, sys
heavy = [m for m in ("h5py", "matplotlib", "dask", "distributed", "optuna", "pyarrow", "vqf", "imufusion", "pyulog")
         if importlib.util.find_spec(m) is not None]
if heavy:
    sys.exit(f"slim install check: the runtime install pulled in {', '.join(heavy)}")
EOF
cd "$T"  # not the clone: the installed package and its installed params only
export NUMBA_CACHE_DIR="$T/numba"
step "replay of a shipped log"
timeout 180 "$V/mav-ahrs" replay "$OLDPWD/sitl_logs/high_dynamic.bin" --csv "$T/rows.csv" >"$T/replay.txt"
grep -q "vs truth" "$T/replay.txt" || { cat "$T/replay.txt"; echo "slim install check: replay printed no score"; exit 1; }
step "the live service against sim-autopilot on 127.0.0.1"
PORT=$(( 20000 + RANDOM % 20000 ))
timeout 60 "$V/mav-ahrs" sim-autopilot --out "udpout:127.0.0.1:$PORT" --scenario stationary --duration 4 \
    --wait-gcs 30 --no-params >"$T/ap.txt" 2>&1 &
AP=$!
timeout 60 "$V/mav-ahrs" run --master "udpin:127.0.0.1:$PORT" --duration 20 --csv "$T/live.csv" >"$T/run.txt" 2>&1 &
RUN=$!
wait $AP || { cat "$T/ap.txt"; echo "slim install check: sim-autopilot failed"; exit 1; }
kill -INT $RUN 2>/dev/null || true
wait $RUN || true
ROWS=$(( $(wc -l <"$T/live.csv") - 1 ))
[ "$ROWS" -gt 100 ] || { cat "$T/run.txt"; echo "slim install check: the live service wrote $ROWS rows"; exit 1; }
step "passed: replay and $ROWS live rows from the runtime install alone"
