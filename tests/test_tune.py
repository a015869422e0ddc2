"""``mav-ahrs tune`` on Optuna: a loadable params file, progress on stderr and the YAML only where asked, a study
in a storage that resumes, and Ctrl-C that keeps the best set found so far."""
import os
import signal
import subprocess
import sys
import time

import yaml

from conftest import ROOT, run_cli
from mav_ahrs.params import load_params

LOG = ROOT / "sitl_logs" / "stationary.bin"


def test_tune_writes_a_loadable_params_file(tmp_path):
    out = tmp_path / "tuned.yaml"
    cp = run_cli("tune", LOG, "--params", "xsens_mti", "--budget", 3, "--out", out, "--seed", 1)
    assert cp.returncode == 0, cp.stderr
    assert cp.stdout == ""  # the YAML goes to --out only
    assert "tune: trial 0 (1/3) cost" in cp.stderr and "(the base set)" in cp.stderr
    p = load_params(out)
    assert p.strategy == "liwang2013" and p.sensor.acc_std_m_s2[0] > 0
    assert out.read_text().startswith("# mav-ahrs tune: best of 3 trials of study")
    cp = run_cli("tune", f"{ROOT / 'sitl_logs' / 'high_dynamic.bin'}@20:40", "--params", "xsens_mti", "--budget", 2)
    assert cp.returncode == 0, cp.stderr
    assert yaml.safe_load(cp.stdout)["strategy"] == "liwang2013"  # no --out: the YAML alone on stdout


def test_tune_study_resumes_from_its_storage(tmp_path):
    import optuna

    db = f"sqlite:///{tmp_path / 'study.db'}"
    args = ("tune", LOG, "--params", "xsens_mti", "--storage", db, "--out", tmp_path / "t.yaml")
    cp = run_cli(*args, "--budget", 3)
    assert cp.returncode == 0, cp.stderr
    cp = run_cli(*args, "--budget", 2, "--jobs", 2)
    assert cp.returncode == 0, cp.stderr
    assert "resuming after 3 trials" in cp.stderr
    (summary,) = optuna.get_all_study_summaries(db)
    study = optuna.load_study(study_name=summary.study_name, storage=db)
    assert len([t for t in study.trials if t.value is not None]) == 5
    assert "best of 5 trials" in (tmp_path / "t.yaml").read_text()


def test_tune_ctrl_c_keeps_the_best_set(tmp_path):
    out = tmp_path / "best.yaml"
    p = subprocess.Popen([sys.executable, "-m", "mav_ahrs.cli", "tune", str(LOG), "--params", "xsens_mti",
                          "--budget", "100000", "--out", str(out)], cwd=ROOT, stderr=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        t_end = time.time() + 120
        line = ""
        while time.time() < t_end and "tune: trial" not in line:
            line = p.stderr.readline()
            assert line or p.poll() is None, "tune ended early"
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "interrupted; the best set so far was kept" in err and "Traceback" not in err
    text = out.read_text()
    assert "interrupted" in text.splitlines()[0]
    assert load_params(out).strategy == "liwang2013"
