"""The paper's claims (§4, Tables 1, 3, 4) on simulated MTi-like logs, on fresh seeds (not the tuning seeds 1-4,
the validation seeds 10-21 or the committed logs' 1001+):
stationary RMS < 0.1°, low dynamic < 0.5°, high dynamic < 1° on every axis, and in high dynamic liwang2013's yaw
below wang2004's and munguia2011's (Table 4's ordering)."""
import pytest

from conftest import ROOT, rms_errors_deg, run_cli

SEEDS = (301, 302, 303)
LIMITS = {"stationary": 0.1, "low-dynamic": 0.5, "high-dynamic": 1.0}


@pytest.mark.parametrize("scenario", list(LIMITS))
@pytest.mark.parametrize("seed", SEEDS)
def test_accuracy_claims(mti, scenario, seed):
    rms = rms_errors_deg(scenario, seed, mti)
    assert (rms < LIMITS[scenario]).all(), f"{scenario} seed {seed}: RMS roll/pitch/yaw {rms} deg"


@pytest.mark.parametrize("seed", SEEDS)
def test_table4_ordering_in_high_dynamic(mti, seed):
    yaw = {s: rms_errors_deg("high-dynamic", seed, mti.replace(strategy=s))[2]
           for s in ("liwang2013", "wang2004", "munguia2011")}
    assert yaw["liwang2013"] < yaw["wang2004"] and yaw["liwang2013"] < yaw["munguia2011"], yaw


def test_compare_on_the_committed_logs():
    """The README's main command: the paper's table layout for the shipped logs (the paper's MTi parameters; the
    default set is for ArduPilot vehicles)."""
    cp = run_cli("compare", ROOT / "sitl_logs" / "stationary.bin", ROOT / "sitl_logs" / "low_dynamic.bin",
                 ROOT / "sitl_logs" / "high_dynamic.bin", "--params", "xsens_mti")
    assert cp.returncode == 0, cp.stderr
    tables = cp.stdout.split("\n\n")
    assert len([t for t in tables if "Yaw/deg" in t]) == 3
    for table, limit in zip([t for t in tables if "Yaw/deg" in t], (0.1, 0.5, 1.0)):
        row = next(line for line in table.splitlines() if "liwang2013" in line)
        vals = [float(v) for v in row.split()[-3:]]
        assert max(vals) < limit, row
        assert "autopilot (ATT)" in table and "wang2004 (AKF_I)" in table and "munguia2011 (AKF_II)" in table
