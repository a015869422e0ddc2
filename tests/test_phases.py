"""Flight phases from the log's own events: replay says which part a score covers, and --in-flight scores the
flight only (dataflash EV, a telemetry log's armed flag)."""
from conftest import ROOT, run_cli, shared_log
from mav_ahrs.io.mavlog import read_log
from mav_ahrs.io.phases import from_events, intervals


def test_flight_intervals_from_events():
    # ARMED, NOT_LANDED, LAND_COMPLETE, NOT_LANDED (a second flight to the end)
    assert from_events([1, 2, 10, 12], [10, 28, 18, 28], 20.0) == [(2.0, 10.0), (12.0, 20.0)]
    assert from_events([1, 9], [10, 11], 20.0) == [(1.0, 9.0)]  # no NOT_LANDED: armed to disarmed
    assert intervals([0, 1, 2, 3], [False, True, True, False], 5.0) == [(1.0, 3.0)]


def test_real_logs_say_when_they_flew():
    c33 = read_log(shared_log("copter33_log171.bin"))  # Copter 3.3: EV without a time field
    assert len(c33.flight) == 1 and 80 < c33.flight[0][0] < 86 and c33.flight[0][1] > 250
    c47 = read_log(shared_log("sitl_copter47_guided.bin"))
    assert len(c47.flight) == 1 and 50 < c47.flight[0][0] < 53
    plane = read_log(shared_log("sitl_plane_vtol.tlog"))  # HEARTBEAT armed flag
    assert plane.flight and plane.flight[0][0] > 600


def test_replay_reports_phases_and_in_flight_scores_the_flight():
    cp = run_cli("replay", shared_log("copter33_log171.bin"))
    assert cp.returncode == 0 and "phases: in flight" in cp.stdout and "--in-flight scores the flight" in cp.stdout
    cp = run_cli("replay", shared_log("copter33_log171.bin"), "--in-flight")
    assert cp.returncode == 0 and "the score covers 82." in cp.stdout, cp.stdout
    cp = run_cli("replay", ROOT / "sitl_logs" / "stationary.bin", "--in-flight")
    assert cp.returncode == 2 and "says nothing of its flight phases" in cp.stderr
