"""The signing state file (``live/signing_state.py``): never overwrites what is not one, says so in one line when
it cannot be used, survives a crash mid-write, and restores replay protection across restarts."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import pytest

from conftest import ROOT
from mav_ahrs.errors import MavAhrsError
from mav_ahrs.live import signing_state
from mav_ahrs.live.wire import SigningCheck
from mav_ahrs.sim.loopback import free_port

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
DECOY = "root:x:0:0:root:/root:/bin/bash\n"


def run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "mav_ahrs.cli", "run", "--master", f"udpin:127.0.0.1:{free_port()}",
                           "--duration", "0.3", "--status-interval", "0", "--signing-passphrase", "mav-ahrs test",
                           "--params", "xsens_mti", *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def one_line_error(cp, *words):
    assert cp.returncode == 2, (cp.returncode, cp.stdout, cp.stderr)
    err = cp.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mav-ahrs: error: ") and "Traceback" not in cp.stderr, cp.stderr
    for w in words:
        assert w in err[0], err[0]
    return err[0]


def test_round_trip_mode_0600_and_the_replay_protection_it_keeps(tmp_path):
    p = tmp_path / "s.json"
    a = SigningCheck(KEY, state_file=p)
    a.streams[(1, 1, 0)] = 123_456
    a.save(force=True)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    assert p.read_text().startswith(signing_state.MAGIC)
    b = SigningCheck(KEY, state_file=p)
    assert b.streams == {(1, 1, 0): 123_456} and b.local_ts >= a.local_ts
    assert not [x for x in os.listdir(tmp_path) if x.endswith(".tmp")]  # no temporary file left behind


def test_a_file_of_an_earlier_version_is_read(tmp_path):
    p = tmp_path / "old.json"
    p.write_text(json.dumps({"local_ts": 5, "streams": {"1,1,0": 99}}))
    assert SigningCheck(KEY, state_file=p).streams == {(1, 1, 0): 99}
    assert p.read_text().startswith(signing_state.MAGIC)  # rewritten in the current format


@pytest.mark.parametrize("content", [DECOY, "", "{}", '{"local_ts": 1}', "\x00" * 64, json.dumps([1, 2])])
def test_a_file_that_is_not_a_signing_state_is_never_overwritten(tmp_path, content):
    p = tmp_path / "passwd"
    p.write_text(content)
    for reset in (False, True):  # not even with --reset-signing-state
        with pytest.raises(MavAhrsError, match="not a mav-ahrs signing state"):
            SigningCheck(KEY, state_file=p, reset=reset)
    assert p.read_text() == content
    assert os.listdir(tmp_path) == ["passwd"]


def test_directory_missing_parent_and_unwritable_place_are_errors(tmp_path):
    with pytest.raises(MavAhrsError, match="is a directory"):
        SigningCheck(KEY, state_file=tmp_path)
    with pytest.raises(MavAhrsError, match="does not exist"):
        SigningCheck(KEY, state_file=tmp_path / "no" / "such" / "s.json")
    with pytest.raises(MavAhrsError, match="cannot be written"):  # even root cannot create files in /proc
        SigningCheck(KEY, state_file="/proc/mav-ahrs-signing-test.json")


def test_damaged_or_foreign_key_state_names_the_file_and_the_remedy(tmp_path):
    p = tmp_path / "s.json"
    SigningCheck(KEY, state_file=p).save(force=True)
    good = p.read_text()
    p.write_text(good[: len(good) // 2])  # cut short (a crash in an old version, a full disk)
    with pytest.raises(MavAhrsError, match=r"is damaged .*--reset-signing-state"):
        SigningCheck(KEY, state_file=p)
    p.write_text(good)
    with pytest.raises(MavAhrsError, match="another signing key"):
        SigningCheck(OTHER, state_file=p)
    c = SigningCheck(OTHER, state_file=p, reset=True)  # ours: reset may start it afresh
    assert c.streams == {} and json.loads(p.read_text())["key"] == signing_state.key_id(OTHER)


def test_the_command_line_refuses_a_decoy_in_one_line_and_leaves_it(tmp_path):
    decoy = tmp_path / "passwd"
    decoy.write_text(DECOY)
    err = one_line_error(run("--signing-state", decoy), "refusing to overwrite", str(decoy))
    err2 = one_line_error(run("--signing-state", decoy, "--reset-signing-state"), "refusing to overwrite")
    assert decoy.read_text() == DECOY, (err, err2)
    one_line_error(run("--signing-state", tmp_path), "is a directory")
    one_line_error(run("--signing-state", "/proc/mav-ahrs-signing-test.json"), "cannot be written")


def test_the_command_line_on_a_damaged_state_then_reset(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(signing_state.MAGIC + ', "key": "0')
    one_line_error(run("--signing-state", p), "is damaged", "--reset-signing-state", str(p))
    cp = run("--signing-state", p, "--reset-signing-state")
    assert cp.returncode == 0, cp.stderr
    assert "started afresh" in cp.stdout
    assert json.loads(p.read_text())["format"] == signing_state.FORMAT
