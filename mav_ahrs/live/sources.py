"""Live sources: the autopilot's MAVLink link and a CAN bus, each turning what arrives into the session's events.

``pump()`` handles what is waiting (bounded, ``MAX_MESSAGES_PER_PUMP``) and returns; ``tick(now)`` does the
source's timers.  A lost link or bus is reported and reopened, never raised.
"""
from __future__ import annotations

import struct
import time

from .. import clock
from ..core._jit import JIT_ENABLED
from ..errors import MavAhrsError
from ..io.mavmsg import IMU_MESSAGES, field_problem
from ..samples import ImuSample
from ..session import ImuRun
from .links import open_link
from .protocol import is_autopilot_heartbeat

MAX_MESSAGES_PER_PUMP = 2000  # messages handled before the loop looks at its timers again
SELECT_TIMEOUT_S = 0.005
DRAIN_S = 5.0  # on a stop signal: what the link already holds is handled for at most this long (``drain``): a
# backlog behind a stalled service is the run's (0.5 s cut it), and a flood cannot hold the stop longer than this
LEFT_COUNT_S = 0.2  # ... and after it, what is still waiting is counted (read and dropped) for at most this long
BEHIND_REPORT_S = 0.5  # a datagram read this long after its arrival: the service says it is behind
REOPEN_DELAY_S = 0.5  # a lost autopilot link is reopened at most this often
BUS_REOPEN_TRIES = 20  # a lost CAN bus: at once, then every 0.25 s, this many times per error
BUS_REOPEN_DELAY_S = 0.25


FLOOD_DATAGRAMS_PER_S = 5000.0  # more than this in one wake-up's worth of time: a flood, stop batching for a while
FLOOD_HOLD_S = 2.0


def batch_wait(svc, t_first: float) -> None:
    """Something has arrived at ``t_first``: let the rest of this wake period arrive too (``latency_s``), so that
    one wake-up handles a burst instead of one datagram.  Bounded by the period and by the service's stop flag."""
    wait = svc.wake_period_s - (time.monotonic() - t_first)
    if wait > 0.0 and not svc.stop_flag.get("sig"):
        time.sleep(wait)


ATT_CONFIRM = 3  # ATTITUDE messages in a row on a restarted clock (``clock``): a spoofed one is no restart


class MavlinkSource:
    """The autopilot link: picks the autopilot, records its messages, reports silences, follows the protocol
    (``AutopilotProtocol``) and pushes IMU samples, parameters, fixes, GNSS velocities and ATTITUDE to the session."""

    def __init__(self, svc):
        from .wire import WireReader

        self.svc = svc  # the service: config, links, session, protocol, counters, log
        self.last_imu_wall = 0.0
        self.last_msg_wall = None
        self.reader = WireReader(self.link, svc.signing)
        self.down = None  # the error that closed the link, while it could not be reopened yet
        self.att_clock = clock.new_state()  # the clock rule on ATTITUDE time: a restarted autopilot, for the protocol
        self.batch_off_until = 0.0  # monotonic time until which a flood keeps the per-datagram wake-ups
        self.lane = None  # the fast lane's receiver (``_lane``), its sample arrays, the locked address's sockaddr
        self.lane_buf = None
        self.lane_lock = None
        self.lane_steady = False  # a steady stream: fixed-cadence wake-ups (``_steady_wake``)
        self.lane_next = 0.0
        self._stream_t = 0.0  # the arrival of the stream read the lane is on (``_pump_stream``)

    @property
    def link(self):
        return self.svc.links[0]

    def describe(self) -> str:
        c = self.svc.cfg
        return (f"waiting for an autopilot heartbeat on {c.master}"
                + (f" (system {c.target_system})" if c.target_system else ""))

    def tick(self, now: float, start: float) -> None:
        """Ask again for the streams when the IMU stops (``auto``: fall back to the next message)."""
        svc, c, p = self.svc, self.svc.cfg, self.svc.proto
        if self.down is not None:  # nothing can arrive while the link is down: no fallback, no requests
            return
        if p.target_system and now - max(self.last_imu_wall, p.last_request_wall) > c.imu_timeout_s:
            if p.imu_type is None and p.last_request_wall > start - 1:
                p.next_candidate(f"no {p.candidates[p.cand_idx]} within {c.imu_timeout_s:g} s")
            svc.request_streams(now)

    def pump(self) -> None:
        """Wait (up to SELECT_TIMEOUT_S) for data, then handle what is waiting: one wake-up per burst."""
        if self.down is not None:  # lost, and not open again yet: try again (reopen waits REOPEN_DELAY_S)
            self.reopen(self.down)
            return
        try:
            if self.lane_steady and self._steady_wake():
                return
            if self.link.select(SELECT_TIMEOUT_S):  # a stream's buffer holds at most an incomplete packet
                t0 = time.monotonic()
                if t0 >= self.batch_off_until:
                    batch_wait(self.svc, t0)
                c0 = self.reader.chunks_read
                lane = self._lane()
                if lane is not None:
                    self._pump_lane(lane)
                    self.lane_steady = self.svc.wake_period_s > 0.0 and time.monotonic() >= self.batch_off_until
                    self.lane_next = t0 + self.svc.wake_period_s
                elif self._stream_lane():
                    self._pump_stream()
                else:
                    for msg, addr, t in self.reader.read(MAX_MESSAGES_PER_PUMP, self.svc.proto.target_system,
                                                          is_autopilot_heartbeat):
                        self.handle(msg, t, addr)
                self._after_read(c0, max(time.monotonic() - t0, 1e-3))
        except (OSError, EOFError) as e:  # a TCP autopilot went away, a serial adapter was unplugged, ...
            self.reopen(e)
        if self.svc.signing is not None:
            self.svc.signing.save()
            if self.svc.signing.save_error:
                self.svc.hint_once("signing-save", f"cannot save the signing state ({self.svc.signing.save_error}): "
                                                   f"replay protection across a restart is lost until it can")

    # ------------------------------------------------------------------ the fast lane (``fastlane.py``)
    def _lane(self):
        """The fast lane's receiver for this link, or None where the per-datagram path must read it (a stream, no
        recvmmsg or arrival stamps, a signed link, a broadcast udpout, ``svc.fast_lane`` off)."""
        r = self.reader
        if not self.svc.cfg.fast_lane or not r.udp or not r.stamped or self.svc.signing is not None:
            return None
        if not r.server and getattr(self.link, "broadcast", False):
            return None
        sock = self.link.port
        if self.lane is None or self.lane.sock is not sock:
            from . import fastlane

            if not fastlane.available():
                return None
            self.lane = fastlane.MmsgReceiver(sock)
            self.lane_buf = _LaneBlock(fastlane.SLOTS)
        return self.lane

    def _stream_lane(self) -> bool:
        """May a serial or TCP link's reads go through the fast lane (``_pump_stream``)?  A stream, the kernels
        compiled (without numba the per-packet path is as fast), no signing, ``fast_lane`` on, an autopilot
        followed (before that only its heartbeat matters, ``read``'s choice)."""
        svc = self.svc
        return (not self.reader.udp and JIT_ENABLED and svc.cfg.fast_lane and svc.signing is None
                and svc.proto.target_system != 0)

    def _pump_stream(self) -> None:
        """``pump``'s reading of a stream through the fast lane: each read's runs of plain IMU packets as blocks
        (``_take_rows``), every other packet through the full path (``handle``), in order."""
        r = self.reader
        r.wait_s = 0.0
        target = self.svc.proto.target_system
        if self.lane_buf is None:
            self.lane_buf = _LaneBlock(r.rows.shape[0])
        for data, _addr, _whole, t in r._chunks(MAX_MESSAGES_PER_PUMP):
            self._stream_t = t
            r.stream(data, target, self._take_rows, self._handle_now)

    def _handle_now(self, msg) -> None:
        self.handle(msg, self._stream_t, None)

    def _take_rows(self, arr, rows, r: int, k: int) -> int:
        """``WireReader.stream``'s offer: the run of plain IMU packets from row ``r`` on, as a block; returns the
        first row not taken."""
        target = self._lane_target()
        if not target:
            return r
        from . import fastlane

        b = self.lane_buf
        r2, n, last = fastlane.ingest_rows(arr, rows, r, k, self._stream_t, target, fastlane.HIGHRES_IMU_ID,
                                           self.last_msg_wall, self.svc.cfg.silence_report_s, b.t, b.gyr, b.acc,
                                           b.mag, b.has_mag, 0)
        if n:
            self.reader.n.fast_lane += n
            self.last_msg_wall = last
            self.last_imu_wall = last
            self.svc.session.push_imu_block(b.t, b.gyr, b.acc, b.mag, b.has_mag, n)
        return r2

    def _steady_wake(self) -> bool:
        """A steady stream through the fast lane: one wake-up per period on a fixed cadence, no ``select`` before it
        (two wake-ups per period cost more than the period's work at 1 kHz).  False, and back to ``select``, when
        nothing came in a period (the stream stopped), a flood began, or the lane is off."""
        svc = self.svc
        lane = self._lane()
        if lane is None or svc.wake_period_s <= 0.0:
            self.lane_steady = False
            return False
        wait = self.lane_next - time.monotonic()
        if wait > 0.0:
            if svc.stop_flag.get("sig"):
                return True
            time.sleep(min(wait, svc.wake_period_s))
        t0 = time.monotonic()
        self.lane_next = max(self.lane_next + svc.wake_period_s, t0)
        c0 = self.reader.chunks_read
        self._pump_lane(lane)
        self._after_read(c0, max(time.monotonic() - t0, svc.wake_period_s))
        self.lane_steady = self.reader.chunks_read > c0 and time.monotonic() >= self.batch_off_until
        return True

    def _after_read(self, c0: int, span_s: float) -> None:
        """After a wake-up's reading (``c0``: ``chunks_read`` before it; ``span_s``: the time it covered): say when
        the service reads behind its link, and stop batching for a while on a flood."""
        r = self.reader
        if r.wait_s > BEHIND_REPORT_S:
            self.svc.log(f"read datagrams {r.wait_s:.1f} s after they arrived: the service is "
                         f"behind its link (a stall, or a machine too slow for this rate: a lower --imu-rate)")
        if r.chunks_read - c0 > FLOOD_DATAGRAMS_PER_S * span_s:
            self.batch_off_until = time.monotonic() + FLOOD_HOLD_S  # a flood: waiting would let the
            # socket's buffer overflow and the kernel drop the autopilot's datagrams with the rest

    def _lane_lock(self):
        """The sockaddr the lane's datagrams must come from: the autopilot's locked address (udpin), or on a udpout
        link the address we send to (the full path takes any other sender)."""
        r = self.reader
        addr = r.locked_addr if r.server else getattr(self.link, "destination_addr", None)
        if self.lane_lock is None or self.lane_lock[0] != addr:
            from . import fastlane

            self.lane_lock = (addr, fastlane.sockaddr_bytes(addr))
        return self.lane_lock[1]

    def _lane_target(self) -> int:
        """The system whose plain IMU datagrams the lane may take now (0: none, everything goes the full path)."""
        svc, p, r = self.svc, self.svc.proto, self.reader
        if not p.target_system or p.imu_type != "HIGHRES_IMU" or svc.record_f is not None:
            return 0
        if self.last_msg_wall is None or (r.server and r.locked_addr is None):
            return 0
        if not svc.session.blocks_ok():
            return 0
        return p.target_system

    def _pump_lane(self, lane) -> None:
        """``pump``'s reading through the fast lane: recvmmsg, the arrivals, the plain IMU datagrams as blocks, and
        everything else through the full per-datagram path, in arrival order."""
        from . import fastlane

        r, b = self.reader, self.lane_buf
        r.wait_s = 0.0
        got = 0
        while got < MAX_MESSAGES_PER_PUMP:
            k = lane.recv(MAX_MESSAGES_PER_PUMP - got)
            if k == 0:
                break
            now = time.monotonic()
            r.last_arrival, wait = fastlane.arrivals(lane.ctl, lane.flags, k, now, now - time.time(),
                                                     r.last_arrival, b.arr_t)
            if wait > r.wait_s:
                r.wait_s = wait
                r.n.longest_wait_s = max(r.n.longest_wait_s, wait)
            r.chunks_read += k
            i = 0
            while i < k:
                target = self._lane_target()
                if target:
                    i, n, last = fastlane.ingest(lane.buf, lane.lens, lane.flags, lane.names, i, k, b.arr_t,
                                                 self._lane_lock(), target, fastlane.HIGHRES_IMU_ID, r.ids,
                                                 r.extras, self.last_msg_wall, self.svc.cfg.silence_report_s, b.t,
                                                 b.gyr, b.acc, b.mag, b.has_mag, 0)
                    if n:
                        r.n.fast_lane += n
                        if r.server:
                            r.locked_seen = last  # what ``lock_reply`` does for each of them
                        self.last_msg_wall = last
                        self.last_imu_wall = last
                        self.svc.session.push_imu_block(b.t, b.gyr, b.acc, b.mag, b.has_mag, n)
                    if i >= k:
                        break
                out = []  # datagram i is no plain IMU packet: the full path
                r.datagram(lane.datagram(i), lane.address(i), True, float(b.arr_t[i]), self.svc.proto.target_system,
                           is_autopilot_heartbeat, out)
                for msg, addr, t in out:
                    self.handle(msg, t, addr)
                i += 1
            got += k
            if k < lane.slots:
                break

    def drain(self, budget_s: float = DRAIN_S) -> None:
        """On a stop signal: handle what the link already holds, without waiting for more (bounded by ``budget_s``:
        a flood cannot hold the stop), so a SIGINT right after the autopilot's last datagram loses none of it."""
        if self.down is not None:
            return
        end = time.monotonic() + budget_s
        while time.monotonic() < end:
            c0 = self.reader.chunks_read
            try:
                got = self.reader.read(MAX_MESSAGES_PER_PUMP, self.svc.proto.target_system, is_autopilot_heartbeat)
            except (OSError, EOFError):
                return
            for msg, addr, t in got:
                self.handle(msg, t, addr)
            if not got and self.reader.chunks_read == c0:
                return
        self.svc.n.left_at_stop += self.reader.discard(LEFT_COUNT_S)  # the budget ran out: say what was left

    def handle(self, msg, now: float, addr=None) -> None:
        svc, n, p, session = self.svc, self.svc.n, self.svc.proto, self.svc.session
        kind = msg.get_type()
        src = msg.get_srcSystem()
        if p.target_system == 0:
            if kind == "HEARTBEAT" and is_autopilot_heartbeat(msg):
                p.target_system = src
                p.target_component = msg.get_srcComponent()
                self.reader.lock_reply(addr, now)
                svc.set_identity(src)
                svc.log(f"following autopilot system {src} component {p.target_component}")
                svc.request_streams(now)
            return
        if src != p.target_system:
            return  # counted by the reader
        self.reader.lock_reply(addr, now, heartbeat=kind == "HEARTBEAT" and is_autopilot_heartbeat(msg))
        if svc.record_f is not None:
            svc.record_f.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
        if self.last_msg_wall is not None:
            silent = now - self.last_msg_wall
            if silent > svc.cfg.silence_report_s:
                n.link_gaps += 1
                n.longest_gap_s = max(n.longest_gap_s, silent)
                svc.log(f"link silent for {silent:.1f} s, data again")
        self.last_msg_wall = now
        problem = field_problem(msg)
        if problem is not None:
            n.bad_fields += 1
            if n.bad_fields == 1 or n.bad_fields % 100 == 0:
                svc.log(f"ignored {problem} ({n.bad_fields} messages with bad fields so far)")
            return
        if kind == "HEARTBEAT":
            pass
        elif kind == "COMMAND_ACK":
            if p.on_ack(msg):
                svc.request_streams(now)
        elif kind in IMU_MESSAGES:
            if p.accepts_imu(kind):
                self.last_imu_wall = now
                session.push_mavlink(msg)  # the session's rules run on the sample clock, as in replay
        else:
            if kind == "ATTITUDE" and clock.clock_step(self.att_clock, msg.time_boot_ms * 1e-3, clock.JUMP_S,
                                                       ATT_CONFIRM) == clock.CONFIRM_REBOOT:
                # a rebooted autopilot has forgotten our stream requests: ask again now rather than after the IMU
                # has been silent for imu_timeout_s (the session's reboot comes from the IMU clock when it streams)
                svc.log("the autopilot's ATTITUDE time restarted: asking for the IMU stream again")
                svc.request_streams(now)
            session.push_mavlink(msg)

    def reopen(self, err) -> None:
        """Report a lost autopilot link and try to open it again (at most twice a second; ``pump`` calls again
        while it stays down); never raise."""
        svc, c = self.svc, self.svc.cfg
        if self.down is None:  # a new loss (not the next attempt after one)
            svc.n.link_errors += 1
            if svc.n.link_errors <= 10 or svc.n.link_errors % 100 == 0:  # a flapping link: not every loss
                svc.log(f"autopilot link {c.master} lost ({err}); reconnecting")
            self.down = err
            try:
                self.link.close()
            except Exception:
                pass
        time.sleep(REOPEN_DELAY_S)
        try:
            m = open_link(c.master, "--master", c.component_id, svc.key, c.allow_unsigned, retries=1, counters=svc.n)
        except MavAhrsError:
            return
        self.down = None
        m.mav.srcSystem = self.link.mav.srcSystem
        m.mav.srcComponent = c.component_id
        if svc.signing is not None:
            m.mav.signing.timestamp = svc.signing.outgoing_timestamp()
        svc.links[0] = m
        self.reader.attach(m)
        svc.set_encoder(m.mav)
        svc.log(f"autopilot link {c.master} open again")
        if svc.proto.target_system:
            svc.request_streams(time.monotonic())


class CanSource:
    """A CAN bus (python-can): frames → the decoder (``io.can``) → IMU samples for the session."""

    def __init__(self, svc):
        from ..io.can import make_decoder, open_bus

        self.svc = svc
        c = svc.cfg
        self.decoder = make_decoder(c.can_profile, c.can_node)
        self.bus = open_bus(c.can)
        self.run = ImuRun()  # the IMU samples of one wake-up, into the estimator as one block

    def describe(self) -> str:
        return f"reading {self.svc.cfg.can_profile} IMU frames on CAN bus {self.svc.cfg.can}"

    def tick(self, now: float, start: float) -> None:
        pass

    def pump(self) -> None:
        import can

        svc, st = self.svc, self.decoder.stats
        for k in range(MAX_MESSAGES_PER_PUMP):
            try:
                msg = self.bus.recv(timeout=SELECT_TIMEOUT_S if k == 0 else 0.0)
                if k == 0 and msg is not None:
                    batch_wait(svc, time.monotonic())  # then take what arrived meanwhile without waiting
            except (can.CanError, OSError) as e:
                self.run.flush(svc.session)  # what was read before the error
                st.bus_errors += 1
                svc.log(f"CAN bus error on {svc.cfg.can}: {e}; reopening")
                self.reopen()
                return
            if msg is None:
                break
            self._frame(msg)
        self.run.flush(svc.session)

    def _frame(self, msg) -> None:
        """One frame off the bus: an error frame is counted, the rest decoded into the session's events."""
        svc, st = self.svc, self.decoder.stats
        if msg.is_error_frame:
            st.error_frames += 1
            if st.error_frames % 100 == 1:
                svc.log(f"CAN error frame on {svc.cfg.can} ({st.error_frames} so far)")
            return
        for ev in self.decoder.events(msg):
            if isinstance(ev, ImuSample):
                if svc.proto.imu_type is None:
                    svc.proto.imu_type = f"CAN {svc.cfg.can_profile}"
                    svc.log(f"using {svc.proto.imu_type} IMU frames")
                self.run.add(svc.session, ev)  # on the sample clock, as ``push(ev, ev.t_s)``
            else:
                self.run.flush(svc.session)  # the samples before it first: arrival order
                svc.session.push(ev)

    def drain(self, budget_s: float = DRAIN_S) -> None:
        """On a stop signal: the frames the bus already holds (``MavlinkSource.drain``)."""
        import can

        end = time.monotonic() + budget_s
        try:
            while time.monotonic() < end:
                try:
                    msg = self.bus.recv(timeout=0.0)
                except (can.CanError, OSError):
                    return
                if msg is None:
                    return
                self._frame(msg)
        finally:
            self.run.flush(self.svc.session)
        end = time.monotonic() + LEFT_COUNT_S  # the budget ran out: count what was left
        while time.monotonic() < end:
            try:
                if self.bus.recv(timeout=0.0) is None:
                    return
            except (can.CanError, OSError):
                return
            self.svc.n.left_at_stop += 1

    def reopen(self) -> None:
        from ..io.can import open_bus

        svc = self.svc
        try:
            self.bus.shutdown()
        except Exception:
            pass
        for k in range(BUS_REOPEN_TRIES):  # bounded; the loop tries again on the next error
            if svc.stop_flag.get("sig"):
                return
            if k:
                time.sleep(BUS_REOPEN_DELAY_S)
            try:
                self.bus = open_bus(svc.cfg.can)
                self.decoder.stats.reopened += 1
                svc.log(f"CAN bus {svc.cfg.can} reopened")
                return
            except MavAhrsError as e:
                svc.log(str(e))

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except Exception:
            pass


class _LaneBlock:
    """The fast lane's arrays for one recvmmsg call: each datagram's arrival, and the samples ``ingest`` took."""

    def __init__(self, n: int):
        import numpy as np

        self.arr_t = np.zeros(n)
        self.t = np.zeros(n)
        self.gyr = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.mag = np.zeros((n, 3))
        self.has_mag = np.zeros(n, dtype=bool)
