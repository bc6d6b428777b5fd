"""Several servos on one bus, read and commanded together (the two-axis bench).

A two-axis bench daisy-chains the tilt servo behind the turntable's on one U2D2. At
100 reads a second per servo, separate READs would cost twice the instruction
overhead and twice the host's turnaround on the line; a Protocol 2.0 SYNC READ asks
every servo for the same block in one instruction packet, and they answer in the
order of its id list (e-manual, "Sync Read"). :class:`TurntableGroup` does that
with dynamixel-sdk's ``GroupSyncRead`` for the instruction and the SDK's packet
reader for each status packet, and hands every status packet to its own
:class:`~drivers.turntable.driver.Turntable`, which judges and decodes it exactly as
it does the reply to its own READ (id, length, servo-side CRC error, Realtime Tick
freshness, position continuity; then unwrapping, error bits): one path, whichever
way the bytes came.

A servo whose status packet is missing, damaged, stale or implausible is read again
on its own (``Turntable.read_state``, one attempt fewer than its retries): a lost
reply costs one servo a retry, never the other servo its reading.

Timing: every servo gets the instruction at the same moment and samples then; the
k-th answers after the k-1 before it. Each state is stamped with its own window,
from before the instruction to the end of its own status packet, so a later
servo's stamp sits later in its (longer) window than its sample by about half the
earlier replies' wire time: a constant offset at a given baud (0.2 ms at 1 Mbps,
3.3 ms at 57600 baud), which the estimator's encoder time offset takes up.

Goals: :meth:`TurntableGroup.set_goals` writes Goal Velocity, Profile Acceleration,
Profile Velocity and Goal Position (addresses 104..119) to several servos in one
SYNC WRITE, so both axes start their moves together. A SYNC WRITE gets no status
packet: every value is checked before it is sent (by each servo's own driver, as
for its own writes), and one SYNC READ of the same block afterwards confirms each
servo took it (after a Bus Watchdog trip a servo refuses goals; that is raised as
the Data Range Error it would have answered a WRITE with).

The servos keep being configured one by one (mode, torque, watchdog, stop) through
their own drivers on the shared ``PortHandler``. Not thread-safe: one thread talks
to one port.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
)

from drivers.turntable.driver import (
    _PORT_FAILURES,
    ALERT,
    STATE_END,
    STATE_START,
    Turntable,
    stop_servos,
)
from drivers.turntable.errors import (
    COMM_RESULT_TEXT,
    PortError,
    PortLostError,
    TurntableError,
    comm_error,
    status_error,
)
from drivers.turntable.state import StopReport, TurntableState

log = logging.getLogger(__name__)

#: the goal block a group writes: Goal Velocity(104), Profile Acceleration(108),
#: Profile Velocity(112), Goal Position(116)
GOAL_START, GOAL_END = 104, 120
GOAL_ITEMS = ("Goal Velocity", "Profile Acceleration", "Profile Velocity", "Goal Position")
ERRNUM_DATA_RANGE = 4

Validate = Callable[[list[int], int, int], str | None]
#: a status packet taken in a group read: (data, error byte, t_after)
Reply = tuple[list[int], int, int]


class TurntableGroup:
    """Servos sharing one ``PortHandler``, read in one SYNC READ, goals in one SYNC WRITE.

    ``TurntableGroup([spin, tilt])`` does no I/O; connect each servo first. States
    come back in the order the servos were given (which is the id list's order, the
    order they answer in).
    """

    def __init__(self, servos: Sequence[Turntable]) -> None:
        if not servos:
            raise ValueError("a group needs at least one servo")
        port = servos[0].port
        if any(tt.port is not port for tt in servos):
            raise ValueError("the servos of a group share one PortHandler (one bus)")
        ids = [tt.servo_id for tt in servos]
        if len(set(ids)) != len(ids):
            raise ValueError(f"servo ids {ids} repeat: every servo on a bus needs its own id")
        self.servos = tuple(servos)
        self.port = port
        self.ph = servos[0].ph
        self.clock = servos[0].clock
        self._by_id = {tt.servo_id: tt for tt in servos}
        self._check_state: dict[int, Validate | None] = {
            tt.servo_id: tt.check_state_reply for tt in servos
        }
        self._state_read = GroupSyncRead(self.port, self.ph, STATE_START, STATE_END - STATE_START)
        for tt in self.servos:
            self._state_read.addParam(tt.servo_id)
        #: SYNC READ / SYNC WRITE instructions sent
        self.transactions = 0
        #: servo states read on their own after their reply in a group read failed
        self.fallbacks = 0

    @property
    def port_name(self) -> str:
        return self.port.getPortName()

    def _where(self) -> str:
        ids = ", ".join(str(tt.servo_id) for tt in self.servos)
        return f"ids {ids} on {self.port_name} at {self.port.getBaudRate()} baud"

    # -- the transaction -----------------------------------------------------------------
    def _sync_read(
        self, group: GroupSyncRead, length: int, validate: dict[int, Validate | None], what: str
    ) -> tuple[int, dict[int, Reply], dict[int, str]]:
        """One SYNC READ: (t_before, the replies taken by id, why others were not).

        Status packets are read until every servo has answered or the SDK's packet
        timeout (set for all of them) runs out; a packet a servo's driver refuses
        (stale, from another request) does not end the wait, a later one of the same
        id may still be its reply.
        """
        if not self.port.is_open or self.port.ser is None:
            raise PortError(f"{what}: {self.port_name} is not open; connect the servos first")
        replies: dict[int, Reply] = {}
        problems: dict[int, str] = {}
        wanted = len(validate)
        t_before = self.clock.now_ns()
        try:
            result = group.txPacket()
            self.transactions += 1
            if result != COMM_SUCCESS:
                self.port.is_using = False  # (a flag left set by a port that threw)
                words = COMM_RESULT_TEXT.get(result, f"result {result}")
                for sid in validate:
                    problems[sid] = f"no group read sent ([TxRxResult] {words})"
                return t_before, replies, problems
            for _ in range(2 * wanted + 2):
                if len(replies) == wanted:
                    break
                rx, result = self.ph.rxPacket(self.port, False)
                t_after = self.clock.now_ns()
                if result == COMM_RX_TIMEOUT:
                    break
                if result != COMM_SUCCESS:
                    continue  # damaged (or cut short): whose it was cannot be trusted
                tt = self._by_id.get(rx[4])
                if tt is None or tt.servo_id not in validate or tt.servo_id in replies:
                    continue  # not asked, or a second answer from one servo
                data, error, reason = tt.judge_reply(
                    rx, length, validate[tt.servo_id], t_before, t_after
                )
                if reason is None:
                    replies[tt.servo_id] = (data, error, t_after)
                    problems.pop(tt.servo_id, None)
                else:
                    problems[tt.servo_id] = reason
                    if reason.startswith("stale"):
                        tt.stale_replies += 1
                    log.debug("%s: id %d: %s; not taken", what, tt.servo_id, reason)
        except _PORT_FAILURES as exc:
            self.port.is_using = False  # the SDK leaves it set when the port throws
            raise _lost(what, self.port_name, exc) from exc
        return t_before, replies, problems

    def _missing(
        self, asked: Sequence[Turntable], replies: dict[int, Reply], problems: dict[int, str], what
    ) -> dict[int, TurntableError]:
        """Why each servo asked has no reply taken (each counts a retry and is logged)."""
        failures = {}
        for tt in asked:
            if tt.servo_id in replies:
                continue
            tt.comm_retries += 1
            reason = problems.get(tt.servo_id)
            failures[tt.servo_id] = (
                tt.refusal(reason, what, count=False)  # (counted when it came)
                if reason is not None
                else comm_error(COMM_RX_TIMEOUT, what, tt._where())
            )
            log.warning("%s (in a group read; read again on its own)", failures[tt.servo_id])
        if failures:
            # let replies still in flight land, so that the SDK's flush before the
            # next instruction removes them instead of it taking one for its answer
            self.clock.sleep(max(self._by_id[sid].resync_s for sid in failures))
        return failures

    # -- state -----------------------------------------------------------------------------
    def read_states(self) -> list[TurntableState]:
        """Every servo's state (as :meth:`Turntable.read_state` gives it), in one SYNC
        READ of addresses 120..146; a servo whose reply failed is read on its own."""
        for tt in self.servos:
            tt.state_read_begins()
        t_before, replies, problems = self._sync_read(
            self._state_read, STATE_END - STATE_START, self._check_state, "read state"
        )
        failures = self._missing(self.servos, replies, problems, "read state")
        out = []
        for tt in self.servos:
            failure = failures.get(tt.servo_id)
            if failure is None:
                data, error, t_after = replies[tt.servo_id]
                out.append(tt.take_state_reply(data, error, t_before, t_after))
                continue
            self.fallbacks += 1
            if tt.retries == 0:
                raise failure
            out.append(tt.read_state(retries=tt.retries - 1))
        return out

    # -- goals -----------------------------------------------------------------------------
    def set_goals(self, goals: Sequence[tuple[Turntable, tuple[int, int, int, int]]]) -> None:
        """Write raw goal blocks (``Turntable.goal_raw``) to several servos in one SYNC
        WRITE, then confirm with one SYNC READ that each servo holds what was sent."""
        if not goals:
            return
        what = "sync write goals"
        writer = GroupSyncWrite(self.port, self.ph, GOAL_START, GOAL_END - GOAL_START)
        expected: dict[int, list[int]] = {}
        for tt, raw in goals:
            if tt.servo_id not in self._by_id or self._by_id[tt.servo_id] is not tt:
                raise ValueError(f"id {tt.servo_id} is not a servo of this group")
            data: list[int] = []
            for name, value in zip(GOAL_ITEMS, raw, strict=True):
                data += tt.table[name].encode(value)
            expected[tt.servo_id] = data
            writer.addParam(tt.servo_id, data)
        if not self.port.is_open or self.port.ser is None:
            raise PortError(f"{what}: {self.port_name} is not open; connect the servos first")
        try:
            result = writer.txPacket()
            self.transactions += 1
        except _PORT_FAILURES as exc:
            self.port.is_using = False
            raise _lost(what, self.port_name, exc) from exc
        if result != COMM_SUCCESS:
            self.port.is_using = False
            raise comm_error(result, what, self._where())
        self._confirm_goals(expected)

    def _confirm_goals(self, expected: dict[int, list[int]]) -> None:
        what = "confirm goals"
        asked = [self._by_id[sid] for sid in expected]
        reader = GroupSyncRead(self.port, self.ph, GOAL_START, GOAL_END - GOAL_START)
        for tt in asked:
            reader.addParam(tt.servo_id)
        validate: dict[int, Validate | None] = {sid: None for sid in expected}
        _, replies, problems = self._sync_read(reader, GOAL_END - GOAL_START, validate, what)
        for sid in self._missing(asked, replies, problems, what):
            tt = self._by_id[sid]
            data, error = tt.read_raw(GOAL_START, GOAL_END - GOAL_START, what)
            replies[sid] = (data, error, 0)
        for sid, sent in expected.items():
            tt = self._by_id[sid]
            data, error, _ = replies[sid]
            if error & 0x7F:
                raise status_error(error & 0x7F, what, tt._where())
            if error & ALERT:
                tt._raise_alarm("sync write goals")
            if list(data) != sent:
                if tt.watchdog_tripped():
                    raise status_error(ERRNUM_DATA_RANGE, "sync write goals", tt._where())
                held = tt.table.decode_block(GOAL_START, data)
                raise TurntableError(
                    f"sync write goals: {tt._where()} did not take its goals "
                    f"(holds {', '.join(f'{k} {v}' for k, v in held.items())}); "
                    "check the cable between the servos"
                )

    # -- stop ------------------------------------------------------------------------------
    def stop(self, timeout_s: float = 5.0) -> list[StopReport]:
        """Every servo to rest, torque off (together: see ``stop_servos``). Never raises."""
        return stop_servos(self.servos, timeout_s)


def _lost(what: str, port_name: str, exc: BaseException) -> PortLostError:
    return PortLostError(
        f"{what}: {port_name} failed ({str(exc).strip() or type(exc).__name__}): "
        "the USB adapter was unplugged or reset; reconnect it and start again"
    )
