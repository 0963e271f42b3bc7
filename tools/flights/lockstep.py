"""`sitl` and `outer-loop` in one process on one simulated clock: the live pipeline, faster than real time
and the same on every run.

Each program is built from its own flags by its own parser and runs its own
code: sitl's SitlProcess steps the simulation, serves MAVLink and puts its
poses; outer-loop's OuterLoop reads its parameters, waits for poses, arms,
flies its plan and lands (outer_loop.main.run, exit codes and report
included). Between them, only what the network did is replaced:
- the MAVLink bytes go through a socketpair (bridge.socket_link): the same
  frames, parsers and signing as over TCP;
- the Zenoh puts go through an in-process router (bridge.local_session):
  the same pose codec, plan epoch and status bytes;
- one LockstepClock (bridge.clock) is the only time. The outer loop is the
  thread; each of its waits runs sitl's steps due before its wake.

What this does not contain: the host's scheduling (no lateness, no jitter:
timing is measured by the benchmarks, tools.bench.bench_live), the impaired MAVLink
links and busy workers (flown in real time, tools.flights.live_experiment), and
signals (a stop is asked for with `stop_outer_loop`). An impairment file's
pose link and loop jitter it does apply (`fly(..., impairment=)`): the pose
bridge's own relay (bridge.lab.impaired_relay) on the lockstep clock, so a
live flight's impaired run can be told from the host's part in it.
"""
from __future__ import annotations

import contextlib
import io
import socket
from pathlib import Path

import numpy as np

from bridge import frames, pose_codec
from bridge.clock import LockstepClock
from bridge.local_session import LocalRouter, LocalSession
from bridge.realtime import DeadlineClock
from bridge.socket_link import SocketConnection
from outer_loop.laws import DIRECT, LAWS


RELEASE_PERIOD_S = 0.0005   # the impaired pose relay's release step: a quarter of the outer loop's cycle


class OuterLoopKilled(BaseException):
    """Raised inside the outer loop to end it where it stands, as a SIGKILL would (no landing, no more
    commands); a BaseException so that its own `except Exception` (level and land) does not catch it."""


class LockstepSitl:
    """sitl alone on a lockstep clock, from its own flags (its MAVLink and Zenoh flags are not used: clients
    join over socketpairs, sessions on the local router); time moves when `advance` is called, or while
    an outer loop flown with it (LockstepFlight) waits."""

    def __init__(self, sitl_argv=()):
        from sitl.main import SitlProcess, build_parser

        self.clock = LockstepClock()
        self.router = LocalRouter()
        sitl_args = build_parser().parse_args([*sitl_argv, "--rt-priority", "0"])
        self.sitl = SitlProcess(sitl_args, self.clock, LocalSession(self.router), mavlink_sockets=[])
        self.keys = self.sitl.keys
        self.truth: list[tuple] = []     # (capture realtime [s], x, y, z, psi) of every truth pose
        self._watch = LocalSession(self.router)
        self._watch.declare_subscriber(self.keys.truth_pose, self._on_truth)
        self.sitl_alive = True
        self.pose_relay = None      # the impaired pose link's relay, once impair_poses has set it up
        self.sitl.start()
        self.clock.add_loop(self.sitl.loop, self.sitl.step)

    def _on_truth(self, sample) -> None:
        p = pose_codec.decode(sample.payload.to_bytes())
        self.truth.append((p.capture_time_s, *p.position, frames.euler_from_quat(p.quaternion)[2]))

    # -- what a test does to the flight -----------------------------------------------------
    def client(self, source_system: int = 255, source_component: int = 190) -> SocketConnection:
        """Another MAVLink client of the vehicle (a ground station, a safety pilot's link)."""
        vehicle_end, client_end = socket.socketpair()
        self.sitl.endpoint.attach(vehicle_end, f"lockstep:client{source_system}")
        return SocketConnection(client_end, "lockstep:sitl", source_system, source_component)

    @staticmethod
    def received(conn: SocketConnection) -> list:
        """Every message that has arrived on a client's connection since the last call (read as pymavlink
        reads, so the connection's own state - flightmode, motors_armed(), messages - follows)."""
        out = []
        while (msg := conn.recv_msg()) is not None:
            out.append(msg)
        return out

    def stream(self, conn: SocketConnection, seconds: float, send=None, period_s: float = 0.02) -> list:
        """send(conn.mav) every period_s (None: nothing) for `seconds` of simulated time, as a client's
        loop would; every message that arrived meanwhile."""
        got = []
        for _ in range(max(1, int(round(seconds / period_s)))):
            if send is not None:
                send(conn.mav)
            self.advance(period_s)
            got += self.received(conn)
        return got

    def command(self, conn: SocketConnection, cmd: int, *params: float, wait_s: float = 0.1):
        """COMMAND_LONG to the vehicle; its COMMAND_ACK's result (None: no answer within wait_s)."""
        p = list(params) + [0.0] * (7 - len(params))
        conn.mav.command_long_send(self.sitl.sysid, 1, cmd, 0, *p)
        acks = [m for m in self.stream(conn, wait_s, period_s=0.01)
                if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        return acks[-1].result if acks else None

    def arm_guided(self, conn: SocketConnection, streams: dict | None = None) -> None:
        """As a client readies the vehicle: the streams asked for ({name: Hz}), GUIDED_NOGPS, armed (refused
        until the pre-arm checks pass, as ArduCopter does: retried)."""
        from pymavlink.dialects.v20 import ardupilotmega as mav

        for name, hz in (streams or {}).items():
            if self.command(conn, mav.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(mav, f"MAVLINK_MSG_ID_{name}"),
                            1e6 / hz) != mav.MAV_RESULT_ACCEPTED:
                raise RuntimeError(f"the vehicle refused the {name} stream")
        if self.command(conn, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 20) != 0:
            raise RuntimeError("the vehicle refused GUIDED_NOGPS")
        for _ in range(40):
            if self.command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED:
                return
            self.advance(0.3)
        raise RuntimeError("the vehicle refused to arm for 12 s")

    def feed(self, conn: SocketConnection, data: bytes) -> None:
        """Raw bytes to the vehicle as fast as its link takes them (a flood, a fuzzer): what the socket
        buffer holds now, then a step for the vehicle to read it, until all is sent."""
        view = memoryview(data)
        while view:
            try:
                n = conn.port.send(view)
            except BlockingIOError:
                n = 0
            view = view[n:]
            self.advance(0.002)

    def when(self, condition, act, period_s: float = 0.01) -> None:
        """act() once, at the first tick (every period_s of simulated time) at which condition() holds."""
        def check():
            if condition():
                act()
                return False
            return True
        self.every(period_s, check)

    def session(self) -> LocalSession:
        """A Zenoh session of its own on the flight's router (a publisher, a recorder)."""
        return LocalSession(self.router)

    def impair_poses(self, link, seed: int, out_key: str) -> None:
        """sitl's mocap poses republished on out_key through the pose link's impairment, as
        bridge.lab.impairment_bridge does live (the same relay, draws by sequence number), each pose sent
        when due to within RELEASE_PERIOD_S of simulated time."""
        from bridge.lab.impaired_relay import ImpairedRelay
        from bridge.lab.impairment_bridge import submit_pose

        session = self.session()
        relay = ImpairedRelay(link, seed, "mocap", session.declare_publisher(out_key).put, clock=self.clock,
                              threaded=False)
        session.declare_subscriber(self.keys.mocap_pose,
                                   lambda sample: submit_pose(relay, bytes(sample.payload.to_bytes())))
        self.every(RELEASE_PERIOD_S, relay.release_due)
        self.pose_relay = relay

    def every(self, period_s: float, fn) -> None:
        """fn() every period_s of simulated time, until it returns False (it may raise OuterLoopKilled)."""
        self.clock.add_loop(DeadlineClock(int(round(period_s * 1e9)), clock=self.clock), fn)

    def kill_sitl(self) -> None:
        """sitl dies where it stands: no more steps, its links closed (a killed process's sockets close)."""
        self.clock.remove_loop(self.sitl.step)
        for link in self.sitl.endpoint.links:
            for peer in link.peers:
                peer.sock.close()
                peer.closed = True
        self.sitl_alive = False

    def advance(self, seconds: float) -> None:
        """Let simulated time run on with nobody in the outer loop's place (after it ended or was killed)."""
        self.clock.sleep(seconds)

    @property
    def t_sim(self) -> float:
        return self.sitl.sim.t

    def stop_sitl(self) -> dict:
        """End sitl as SIGTERM would (its report written if --report was given); its final status."""
        if not self.sitl_alive:
            return {}
        self.clock.remove_loop(self.sitl.step)
        self.sitl.stop_reason = "SIGTERM"
        with contextlib.redirect_stdout(io.StringIO()):
            self.sitl.shutdown()
        self.sitl_alive = False
        return self.sitl.status()


class LockstepFlight(LockstepSitl):
    """sitl and outer-loop, each from its own flags, joined by a socketpair and the local router."""

    def __init__(self, sitl_argv=(), outer_argv=()):
        from outer_loop.main import OuterLoop, parse_args

        super().__init__(sitl_argv)
        vehicle_end, outer_end = socket.socketpair()
        self._outer_end = outer_end
        self.sitl.endpoint.attach(vehicle_end, "lockstep:outer-loop")
        self.outer_args = parse_args([*outer_argv, "--rt-priority", "0"])
        self.outer = OuterLoop(self.outer_args, self.clock, LocalSession(self.router),
                               connect=lambda sysid, comp: SocketConnection(outer_end, "lockstep:sitl", sysid, comp))

    def phase(self) -> str | None:
        """The phase of the outer loop's newest log row (None before its log is open)."""
        from outer_loop.flight_log import COL, PHASES

        log = self.outer.log
        return None if log is None else PHASES[int(log.row[COL["phase"]])]

    # -- the flight --------------------------------------------------------------------------
    def fly(self) -> dict:
        """The outer loop from its preparation to its exit; returns what fly_live returns for a process
        (exit code, its stdout and stderr, the log's path, the truth poses). An OuterLoopKilled ends it with
        exit code None and the outer loop's end of the link closed."""
        from outer_loop.main import run

        out, err = io.StringIO(), io.StringIO()
        code = None
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = run(self.outer)
            except OuterLoopKilled:
                self._outer_end.close()
                if self.outer.log is not None:
                    self.outer.log.close()
        return {"returncode": code, "stdout": out.getvalue(), "stderr": err.getvalue(),
                "log": self.outer_args.log, "truth": np.array(sorted(self.truth))}


def fly(scheme: str, trajectory: str, scenario: str, seed: int, out: Path, duration: float = 35.0,
        extra_outer: tuple = (), extra_sitl: tuple = (), impairment: str | None = None) -> dict:
    """One lockstep flight laid out as tools.flights.live_experiment.fly_live lays out a live one (the same file
    names in `out`, the same result keys, the same score). An impairment file applies as fly_live applies
    it, the pose link and the loop jitter; one that impairs the MAVLink links or loads the CPU is refused
    (those need the real-time programs)."""
    from bridge.impairment import load_impairment
    from tools.flights.live_experiment import (CYCLE_OFFSET_S, IMPAIRED_KEY, events_alignment, run_label, score,
                                              score_window)
    from outer_loop.flight_log import read_log

    imp = load_impairment(impairment) if impairment else None
    if imp is not None and not imp.pose_only:
        raise ValueError(f"impairment {imp.name}: lockstep impairs the pose link and the loops' timing only; "
                         "its MAVLink links or busy workers need a live flight (tools.flights.live_experiment)")
    out.mkdir(parents=True, exist_ok=True)
    direct = ("--direct",) if LAWS[scheme].command_kind == DIRECT else ()   # sitl must accept thrust/torques
    jitter = ("--loop-jitter-s", str(imp.loop_jitter_s)) if imp is not None and imp.loop_jitter_s > 0 else ()
    poses = ("--pose-key", IMPAIRED_KEY) if imp is not None else ()
    label = run_label(scheme, trajectory)
    sitl_report = out / f"sitl-{label}.json"
    log_path = out / f"outer-{label}.qblog"
    flight = LockstepFlight(
        ("--scenario", scenario, "--seed", str(seed), "--report", str(sitl_report), *direct, *jitter, *extra_sitl),
        ("--scheme", scheme, "--trajectory", trajectory, "--duration", str(duration), "--log", str(log_path),
         "--seed", str(seed), "--align-to-poses", str(CYCLE_OFFSET_S), *poses, *jitter, *extra_outer))
    if imp is not None:
        flight.impair_poses(imp.mocap, seed, IMPAIRED_KEY)
    result = flight.fly()
    if imp is not None:
        result["pose_link"] = dict(flight.pose_relay.counts)   # what the relay did: received, lost, sent...
    result["sitl"] = flight.stop_sitl()
    result["events"] = events_alignment(result["sitl"], scenario)
    if result["returncode"] == 0:   # as fly_live scores
        _, log = read_log(log_path)
        try:
            result["score"] = score(result["truth"], log, trajectory, score_window(duration))
        except ValueError as exc:
            result["score"], result["score_error"] = None, str(exc)
    return result

