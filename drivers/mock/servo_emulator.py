"""A Dynamixel X-series servo in software, speaking Protocol 2.0 byte for byte.

The emulator holds the model's control table as a byte array (defaults from the
e-manual), receives instruction packets as bytes and answers with status packets as
bytes. What it models, from the e-manual:

* instructions PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT, CLEAR,
  SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE, broadcast id 0xFE (no status for
  broadcast READ/WRITE; every servo answers a broadcast PING, by id order);
  FAST_SYNC_READ / FAST_BULK_READ are not modelled (unanswered), any other
  instruction gets "Instruction Error";
* status errors: CRC (bad instruction CRC), Data Range (outside an item's fixed
  range, or a goal write after a Bus Watchdog trip), Data Length (a write covering
  part of an item), Data Limit (outside a limit register: Velocity Limit, Position
  Limits in Position Control Mode, PWM/Current Limit), Access (read-only or undefined
  address, EEPROM written with torque on), Result Fail (torque on while a shutdown
  error is latched, CLEAR while moving), and the alert bit 0x80 while Hardware Error
  Status is non-zero;
* Status Return Level (0: PING only, 1: PING and READ, 2: all), Return Delay Time
  (reported to the transport, which turns it into time on the wire), ID and baud
  changes effective after the status packet, a wrong baud on the line (the servo
  sees garbage and stays silent), indirect addresses;
* the Bus Watchdog: armed with 1..127 (x 20 ms) while torque is on, it stops the plate
  at once (profile taken as 0) when no instruction packet came for that long, writes
  -1 and refuses goal writes with Data Range Error until 0 is written;
* hardware errors on demand (overload, overheating, input voltage, ...): the bit is
  latched in Hardware Error Status, torque drops if the bit is in Shutdown(63), and
  only REBOOT clears it;
* Present Position from the plant's angle (4096 counts/rev, 32-bit multi-turn,
  reset to one turn at boot, on switching to Position Control Mode and on torque-on
  in it, as the e-manual says), Present Velocity (0.229 rpm units), trajectories,
  Moving / Moving Status, a small Present Current (XM) or Present Load (XL), input
  voltage and temperature.

Motion goes through :class:`common.plate.PlatePlant` at clock time: Goal
Velocity (velocity mode) and Goal Position (position modes) with Profile Acceleration
/ Profile Velocity become plant commands; torque off lets the gearbox brake the plate.
A Profile value of 0 means "unlimited" on a real servo; here it is
``UNLIMITED_ACCEL_RAD_S2`` and the Velocity Limit, since the plant needs finite limits.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from common.clock import Clock
from common.plate import PlatePlant
from drivers.mock import servo_protocol as sp
from drivers.turntable.control_table import (
    ACCELERATION_RAD_S2,
    BAUD_CODES,
    BAUD_RATES,
    CURRENT_A,
    EXTENDED_POSITION_LIMIT,
    HARDWARE_ERROR_BITS,
    LOAD_PERCENT,
    POSITION_RAD,
    RETURN_DELAY_S,
    TICK_MODULUS,
    VELOCITY_RAD_S,
    WATCHDOG_S,
    Area,
    ControlItem,
    ControlTable,
    OperatingMode,
    block_struct,
    control_table,
)

#: what "Profile Acceleration = 0" (unlimited) turns into: the velocity loop's step
#: response on a bench plate, and the deceleration of a Bus Watchdog stop
UNLIMITED_ACCEL_RAD_S2 = 100.0
#: the servo is deaf this long after a REBOOT instruction
BOOT_TIME_S = 0.1
#: no-load speed at 12 V used to scale Present PWM (XM430-W350: 46 rpm)
NO_LOAD_SPEED_RAD_S = 46 * 2 * math.pi / 60

_GOAL_ITEMS = ("Goal PWM", "Goal Current", "Goal Velocity", "Goal Position")
_DYNAMIC_START, _DYNAMIC_END = 120, 148  # Realtime Tick .. Backup Ready
#: the present values _refresh writes, in address order ("load": Present Current on
#: XM models, Present Load on XL models)
_PRESENT_ITEMS = (
    "Realtime Tick",
    "Moving",
    "Moving Status",
    "Present PWM",
    "load",
    "Present Velocity",
    "Present Position",
    "Velocity Trajectory",
    "Position Trajectory",
    "Present Input Voltage",
    "Present Temperature",
)
#: the settings _refresh reads, in address order
_REFRESH_ITEMS = (
    "Operating Mode",
    "Homing Offset",
    "Moving Threshold",
    "Torque Enable",
    "Bus Watchdog",
    "Goal Velocity",
    "Profile Acceleration",
    "Profile Velocity",
    "Goal Position",
)
_REPLY_FAULTS = ("drop", "corrupt", "late")
#: Indirect Data 1..28 and 29..56 (first and last address of each run)
_INDIRECT_DATA = ((224, 251), (634, 661))


@dataclass
class Reply:
    """A status packet and when it leaves: ``slot`` orders replies on a shared bus."""

    data: bytes
    return_delay_s: float
    slot: int = 0


class ServoEmulator:
    """One Protocol 2.0 servo driving a :class:`PlatePlant` on ``clock``."""

    def __init__(
        self,
        plant: PlatePlant,
        clock: Clock,
        model: str = "XM430-W350",
        servo_id: int = 1,
        baud: int = 57600,
        *,
        firmware: int = 46,
        supply_voltage: float = 12.0,
        ambient_c: float = 28.0,
    ) -> None:
        if baud not in BAUD_CODES:
            raise ValueError(f"baud {baud} is not a Dynamixel baud rate: {sorted(BAUD_CODES)}")
        if not 0 <= servo_id <= sp.MAX_ID:
            raise ValueError(f"servo id {servo_id} outside 0..{sp.MAX_ID}")
        self.plant = plant
        self.clock = clock
        self.table: ControlTable = control_table(model)
        self.model = model
        self.firmware = firmware
        self.supply_voltage = supply_voltage
        self.ambient_c = ambient_c
        self._items = self.table.by_name
        self._mem = bytearray(self.table.size)
        # derived from the table: each item's address and struct (None: no struct
        # code for its size), and one struct for all the present values of _refresh
        self._codecs = {
            item.name: (item.address, block_struct(item.address, [item]))
            for item in self._items.values()
        }
        # one-byte unsigned items read at every packet: straight from memory
        self._id_at = self._byte_item("ID")
        self._baud_at = self._byte_item("Baud Rate")
        self._torque_at = self._byte_item("Torque Enable")
        self._level_at = self._byte_item("Status Return Level")
        self._delay_at = self._byte_item("Return Delay Time")
        self._watchdog_at = self._items["Bus Watchdog"].address
        self._hw_error_at = self._byte_item("Hardware Error Status")
        self._has_current = "Present Current" in self._items
        load = "Present Current" if self._has_current else "Present Load"
        self._present_names = tuple(load if n == "load" else n for n in _PRESENT_ITEMS)
        present = [self._items[n] for n in self._present_names]
        self._present_at = present[0].address
        self._present = block_struct(self._present_at, present)
        assert self._present is not None, "present values overlap in the control table"
        # the settings _refresh needs, in one unpack (they are read at every READ)
        settings = sorted((self._items[n] for n in _REFRESH_ITEMS), key=lambda i: i.address)
        self._settings_at = settings[0].address
        self._settings = block_struct(self._settings_at, settings)
        assert [i.name for i in settings] == list(_REFRESH_ITEMS), "_REFRESH_ITEMS out of order"
        assert self._settings is not None, "_refresh's settings overlap in the control table"
        self._reader = sp.PacketReader()
        self._faults: deque[str] = deque()
        self._held: list[Reply] = []
        self._registered: tuple[int, bytes] | None = None
        self.hardware_error_bits = 0
        self._voltage_override: float | None = None
        self._temperature_override: float | None = None
        now = clock.now_ns()
        self._boot_ns = now
        self._deaf_until_ns = now
        self._last_rx_ns = now
        self._pos_offset = 0  # counts added to the plant angle (multi-turn resets)
        self.packets_received = 0
        self._load_defaults(eeprom=True)
        self._set("ID", servo_id)
        self._set("Baud Rate", BAUD_CODES[baud])
        self._set("Firmware Version", firmware)
        self._reset_to_one_turn()

    def _byte_item(self, name: str) -> int:
        item = self._items[name]
        assert item.size == 1 and not item.signed, f"{name} is not a one-byte unsigned item"
        return item.address

    # -- identity -----------------------------------------------------------------
    @property
    def servo_id(self) -> int:
        return self._mem[self._id_at]

    @property
    def baud(self) -> int:
        return BAUD_RATES[self._mem[self._baud_at]]

    @property
    def torque(self) -> bool:
        return self._mem[self._torque_at] == 1

    @property
    def mode(self) -> int:
        return self._get("Operating Mode")

    def _t(self, now_ns: int | None = None) -> float:
        return (self.clock.now_ns() if now_ns is None else now_ns) * 1e-9

    # -- raw register access (the test's backdoor, not the wire) ----------------------
    def _get(self, name: str) -> int:
        address, codec = self._codecs[name]
        if codec is None:
            item = self._items[name]
            return item.decode(self._mem[item.address : item.end])
        return codec.unpack_from(self._mem, address)[0]

    def _set(self, name: str, raw: int) -> None:
        address, codec = self._codecs[name]
        if codec is not None:
            try:  # (pack, not pack_into: a failed pack_into leaves zeros behind)
                self._mem[address : address + codec.size] = codec.pack(raw)
                return
            except struct.error:
                pass  # not an int, or out of range: ControlItem.encode says which
        item = self._items[name]
        self._mem[item.address : item.end] = item.encode(raw)

    def register(self, name: str) -> int:
        """The raw value the servo holds now (present values refreshed)."""
        self.update()
        self._refresh(self.clock.now_ns())
        return self._get(name)

    def set_register(self, name: str, raw: int) -> None:
        """Set a register behind the protocol's back (test set-up, e.g. a firmware quirk)."""
        self._set(name, raw)

    def _load_defaults(self, *, eeprom: bool, keep: tuple[str, ...] = ()) -> None:
        for item in self.table.items:
            if item.name in keep or (item.area is Area.EEPROM and not eeprom):
                continue
            if item.default is not None:
                self._mem[item.address : item.end] = item.encode(item.default)
        self._set("Model Number", self.table.model_number)
        self._set("Firmware Version", self.firmware)

    # -- faults on demand -----------------------------------------------------------
    def inject_reply_fault(self, kind: str, count: int = 1) -> None:
        """Spoil the next ``count`` status packets.

        ``drop``: executed but never answered; ``corrupt``: answered with a wrong CRC;
        ``late``: answered only after the next instruction packet arrives (ahead of its
        reply), as a stalled host sees a status packet that missed its timeout.
        """
        if kind not in _REPLY_FAULTS:
            raise ValueError(f"reply fault {kind!r} not one of {_REPLY_FAULTS}")
        self._faults.extend([kind] * count)

    def inject_reboot(self) -> None:
        """The servo reboots on its own now (a supply dip, a firmware watchdog): RAM back
        to its defaults (torque off, the plate coasts), deaf for the boot time."""
        self._reboot()

    def inject_hardware_error(self, name: str) -> None:
        """Latch a hardware error: 'overload', 'overheating', 'input voltage', ..."""
        bits = {v: k for k, v in HARDWARE_ERROR_BITS.items()}
        if name not in bits:
            raise ValueError(f"hardware error {name!r} not one of {sorted(bits)}")
        now = self.clock.now_ns()
        self._check_watchdog(now)
        bit = 1 << bits[name]
        self.hardware_error_bits |= bit
        if name == "overheating":
            self._temperature_override = self._get("Temperature Limit") + 2.0
        elif name == "input voltage":
            self._voltage_override = self._get("Min Voltage Limit") * 0.1 - 1.5
        self._set("Hardware Error Status", self.hardware_error_bits)
        if self._get("Shutdown") & bit and self.torque:
            self._set("Torque Enable", 0)
            self.plant.torque_off(self._t(now))

    # -- the wire ---------------------------------------------------------------------
    def receive(self, data: bytes, baud: int | None = None) -> list[Reply]:
        """Bytes arriving on the bus at ``baud``; returns this servo's status packets."""
        if baud is not None and baud != self.baud:
            # a UART at the wrong speed sees framing errors, not packets
            self._reader.clear()
            return []
        return self.receive_packets(list(self._reader.feed(bytes(data))))

    def receive_packets(self, packets: list[sp.Packet], baud: int | None = None) -> list[Reply]:
        """Whole packets framed from the bus (by a :class:`ServoBus` for all its servos
        at once, when none of them holds a partial packet: what each would have framed)."""
        if baud is not None and baud != self.baud:
            self._reader.clear()
            return []
        now = self.clock.now_ns()
        out: list[Reply] = []
        for packet in packets:
            # a late status packet lands while the next instruction is on the line
            out.extend(self._held)
            self._held.clear()
            reply = self._handle(packet, now)
            if reply is None:
                continue
            fault = self._faults.popleft() if self._faults else None
            if fault == "drop":
                continue
            if fault == "corrupt":
                reply.data = reply.data[:-1] + bytes([reply.data[-1] ^ 0x5A])
            if fault == "late":
                self._held.append(reply)
                continue
            out.append(reply)
        return out

    def exchange(self, data: bytes) -> bytes:
        """Instruction bytes in, status bytes out (at this servo's baud); for tests."""
        return b"".join(r.data for r in self.receive(data))

    def update(self) -> None:
        """Let time-driven behaviour (the Bus Watchdog) catch up with the clock."""
        self._check_watchdog(self.clock.now_ns())

    # -- packet handling --------------------------------------------------------------
    def _handle(self, pkt: sp.Packet, now: int) -> Reply | None:
        if now < self._deaf_until_ns:
            return None
        my_id = self.servo_id
        if pkt.packet_id not in (my_id, sp.BROADCAST_ID):
            return None
        unicast = pkt.packet_id == my_id
        if not pkt.crc_ok:
            return self._status(sp.ERR_CRC, b"", "other") if unicast else None
        self._check_watchdog(now)
        self._last_rx_ns = now
        self.packets_received += 1
        inst, p = pkt.instruction, pkt.params
        after: Callable[[], None] | None = None
        reply: Reply | None
        if inst == sp.PING:
            reply = self._status(0, self._ping_params(), "ping")
            if not unicast and reply is not None:
                reply.slot = my_id
        elif inst == sp.READ:
            reply = self._read(p, now) if unicast else None
        elif inst in (sp.WRITE, sp.REG_WRITE):
            if len(p) < 3:
                err = sp.ERR_DATA_LENGTH
            else:
                addr, data = p[0] | (p[1] << 8), bytes(p[2:])
                err = self._check_write(addr, data)
                if err == 0 and inst == sp.WRITE:
                    after = self._apply_write(addr, data, now)
                elif err == 0:
                    self._registered = (addr, data)
                    self._set("Registered Instruction", 1)
            reply = self._status(err, b"", "other") if unicast else None
        elif inst == sp.ACTION:
            err = self._action(now)
            reply = self._status(err, b"", "other") if unicast else None
        elif inst == sp.REBOOT:
            reply = self._status(0, b"", "other") if unicast else None
            after = self._reboot
        elif inst == sp.FACTORY_RESET:
            err, after = self._factory_reset(p, unicast)
            reply = self._status(err, b"", "other") if unicast else None
        elif inst == sp.CLEAR:
            err = self._clear(p, now)
            reply = self._status(err, b"", "other") if unicast else None
        elif inst in (sp.SYNC_READ, sp.BULK_READ) and not unicast:
            reply = self._group_read(inst, p, now)
        elif inst in (sp.SYNC_WRITE, sp.BULK_WRITE) and not unicast:
            after = self._group_write(inst, p, now)
            reply = None
        elif not unicast:
            reply = None  # FAST_SYNC_READ, FAST_BULK_READ, unknown broadcasts: silence
        else:
            reply = self._status(sp.ERR_INSTRUCTION, b"", "other")
        if after is not None:
            after()
        return reply

    def _status(self, error: int, params: bytes, kind: str) -> Reply | None:
        mem = self._mem
        level = mem[self._level_at]
        if (kind == "other" and level < 2) or (kind == "read" and level < 1):
            return None
        if self.hardware_error_bits:
            error |= sp.ERR_ALERT
        delay = mem[self._delay_at] * RETURN_DELAY_S
        return Reply(sp.status_packet(mem[self._id_at], error, params), delay)

    def _ping_params(self) -> bytes:
        n = self.table.model_number
        return bytes([n & 0xFF, n >> 8, self.firmware])

    # -- reads ----------------------------------------------------------------------
    def _read(self, p: bytes, now: int) -> Reply | None:
        if len(p) != 4:
            return self._status(sp.ERR_DATA_LENGTH, b"", "read")
        addr, length = p[0] | (p[1] << 8), p[2] | (p[3] << 8)
        data = self._read_bytes(addr, length, now)
        if data is None:
            return self._status(sp.ERR_ACCESS, b"", "read")
        return self._status(0, data, "read")

    def _read_bytes(self, addr: int, length: int, now: int) -> bytes | None:
        end = addr + length
        if length == 0 or end > self.table.size:
            return None
        self._refresh(now)
        if end <= _INDIRECT_DATA[0][0]:  # (the state block: nothing indirect in it)
            return bytes(self._mem[addr:end])
        data = bytearray(self._mem[addr:end])
        for lo, hi in _INDIRECT_DATA:  # only there can _indirect_target find one
            for i in range(max(addr, lo), min(end, hi + 1)):
                target = self._indirect_target(i)
                if target is not None:
                    data[i - addr] = self._mem[target]
        return bytes(data)

    def _indirect_target(self, address: int) -> int | None:
        (lo1, hi1), (lo2, hi2) = _INDIRECT_DATA
        if lo1 <= address <= hi1:
            n = address - lo1 + 1
        elif lo2 <= address <= hi2:
            n = address - lo2 + 29
        else:
            return None
        target = self._get(f"Indirect Address {n}")
        return target if target < len(self._mem) else None

    def _group_read(self, inst: int, p: bytes, now: int) -> Reply | None:
        my_id = self.servo_id
        if inst == sp.SYNC_READ:
            if len(p) < 5:
                return None
            addr, length, ids = p[0] | (p[1] << 8), p[2] | (p[3] << 8), list(p[4:])
            if my_id not in ids:
                return None
            slot = ids.index(my_id)
        else:
            entries = [p[i : i + 5] for i in range(0, len(p) - len(p) % 5, 5)]
            ids = [e[0] for e in entries]
            if my_id not in ids:
                return None
            slot = ids.index(my_id)
            e = entries[slot]
            addr, length = e[1] | (e[2] << 8), e[3] | (e[4] << 8)
        data = self._read_bytes(addr, length, now)
        reply = (
            self._status(sp.ERR_ACCESS, b"", "read")
            if data is None
            else self._status(0, data, "read")
        )
        if reply is not None:
            reply.slot = slot
        return reply

    # -- writes ---------------------------------------------------------------------
    def _resolve(self, addr: int, data: bytes) -> list[tuple[int, bytes]]:
        """A write as runs of (address, bytes), indirect data mapped to its targets."""
        runs: list[tuple[int, bytearray]] = []
        for k, b in enumerate(data):
            a = addr + k
            target = self._indirect_target(a)
            a = a if target is None else target
            if runs and runs[-1][0] + len(runs[-1][1]) == a:
                runs[-1][1].append(b)
            else:
                runs.append((a, bytearray([b])))
        return [(a, bytes(d)) for a, d in runs]

    def _check_write(self, addr: int, data: bytes) -> int:
        if addr + len(data) > self.table.size:
            return sp.ERR_ACCESS
        for a, d in self._resolve(addr, data):
            err = self._check_run(a, d)
            if err:
                return err
        return 0

    def _check_run(self, addr: int, data: bytes) -> int:
        end = addr + len(data)
        items = self.table.items_in(addr, end)
        if any(i.address < addr or i.end > end for i in items):
            return sp.ERR_DATA_LENGTH
        if sum(i.size for i in items) != len(data):
            return sp.ERR_ACCESS  # bytes outside any item
        torque = self.torque
        for item in items:
            if item.name.startswith("Indirect Data"):
                continue  # an indirect address pointing at indirect data: plain bytes
            raw = item.decode(data[item.address - addr : item.end - addr])
            err = self._check_value(item, raw, torque)
            if err:
                return err
        return 0

    def _check_value(self, item: ControlItem, raw: int, torque: bool) -> int:
        if not item.writable:
            return sp.ERR_ACCESS
        if item.area is Area.EEPROM and torque:
            return sp.ERR_ACCESS  # EEPROM is locked while torque is on
        if item.name in _GOAL_ITEMS and self._get("Bus Watchdog") == -1:
            return sp.ERR_DATA_RANGE  # goals are read-only after a watchdog trip
        if not item.in_range(raw):
            return sp.ERR_DATA_RANGE
        if item.name == "Goal Position":
            if self.mode == OperatingMode.POSITION and not (
                self._get("Min Position Limit") <= raw <= self._get("Max Position Limit")
            ):
                return sp.ERR_DATA_LIMIT
        elif item.limit is not None:
            lo, hi = (self._limit_value(name) for name in item.limit)
            if not lo <= raw <= hi:
                return sp.ERR_DATA_LIMIT
        shut_down = self._get("Shutdown") & self.hardware_error_bits
        if item.name == "Torque Enable" and raw == 1 and shut_down:
            return sp.ERR_RESULT_FAIL  # only a reboot re-arms a shut-down servo
        return 0

    def _limit_value(self, name: str) -> int:
        return -self._get(name[1:]) if name.startswith("-") else self._get(name)

    def _apply_write(self, addr: int, data: bytes, now: int) -> Callable[[], None] | None:
        """Store a checked write and act on it; returns what waits for after the reply.

        Goals are acted on after every other item of the same packet is in: a goal
        moves with the profile written beside it (a write of 104..119 puts Goal
        Velocity before Profile Acceleration in address order).
        """
        deferred: list[Callable[[], None]] = []
        goals: list[tuple[ControlItem, int, int]] = []
        for a, d in self._resolve(addr, data):
            for item in self.table.items_in(a, a + len(d)):
                old = self._get(item.name)
                new = item.decode(d[item.address - a : item.end - a])
                if item.name in ("ID", "Baud Rate", "Status Return Level"):
                    # takes effect once this status packet is out
                    deferred.append(lambda n=item.name, v=new: self._set(n, v))
                    continue
                if item.name in _GOAL_ITEMS:
                    goals.append((item, old, new))
                    continue
                self._mem[item.address : item.end] = item.encode(new)
                self._on_write(item.name, old, new, now)
        for item, old, new in goals:
            self._mem[item.address : item.end] = item.encode(new)
            self._on_write(item.name, old, new, now)
        if not deferred:
            return None

        def run_deferred() -> None:
            for f in deferred:
                f()

        return run_deferred

    def _action(self, now: int) -> int:
        if self._registered is None:
            return sp.ERR_INSTRUCTION
        addr, data = self._registered
        self._registered = None
        self._set("Registered Instruction", 0)
        err = self._check_write(addr, data)
        if err == 0:
            after = self._apply_write(addr, data, now)
            if after is not None:
                after()
        return err

    def _group_write(self, inst: int, p: bytes, now: int) -> Callable[[], None] | None:
        my_id = self.servo_id
        if inst == sp.SYNC_WRITE:
            if len(p) < 4:
                return None
            addr, length = p[0] | (p[1] << 8), p[2] | (p[3] << 8)
            body = p[4:]
            for i in range(0, len(body) - length, length + 1):
                if body[i] == my_id:
                    data = bytes(body[i + 1 : i + 1 + length])
                    if len(data) == length and self._check_write(addr, data) == 0:
                        return self._apply_write(addr, data, now)
            return None
        i = 0
        while i + 5 <= len(p):
            sid, addr, length = p[i], p[i + 1] | (p[i + 2] << 8), p[i + 3] | (p[i + 4] << 8)
            data = bytes(p[i + 5 : i + 5 + length])
            if sid == my_id and len(data) == length and self._check_write(addr, data) == 0:
                return self._apply_write(addr, data, now)
            i += 5 + length
        return None

    # -- what writes do -------------------------------------------------------------
    def _on_write(self, name: str, old: int, new: int, now: int) -> None:
        t = self._t(now)
        if name == "Torque Enable" and new != old:
            if new:
                self._torque_on(t)
            else:
                self.plant.torque_off(t)
        elif name == "Goal Velocity" and self.torque and self.mode == OperatingMode.VELOCITY:
            self.plant.command_velocity(t, new * VELOCITY_RAD_S, self._accel_limit())
        elif name == "Goal Position" and self.torque and self.mode in _POSITION_MODES:
            self._command_position(t, new)
        elif name == "Operating Mode" and new != old:
            # e-manual: switching modes resets the profile and the PWM / current goals
            self._set("Profile Acceleration", 0)
            self._set("Profile Velocity", 0)
            self._set("Goal PWM", self._get("PWM Limit"))
            if "Goal Current" in self._items:
                self._set("Goal Current", self._get("Current Limit"))
            if new == OperatingMode.POSITION:
                self._reset_to_one_turn()
        elif name == "Bus Watchdog":
            self._last_rx_ns = now

    def _torque_on(self, t: float) -> None:
        mode = self.mode
        if mode == OperatingMode.VELOCITY:
            rate = self._get("Goal Velocity") * VELOCITY_RAD_S
            self.plant.command_velocity(t, rate, self._accel_limit())
        elif mode in _POSITION_MODES:
            if mode == OperatingMode.POSITION:
                self._reset_to_one_turn()
            # the servo holds where it is: Goal Position becomes Present Position
            self._refresh(round(t * 1e9))
            here = self._get("Present Position")
            self._set("Goal Position", here)
            self._command_position(t, here)
        else:  # current / PWM modes: no torque model; the plate is left to the brake
            self.plant.torque_off(t)

    def _accel_limit(self) -> float:
        raw = self._get("Profile Acceleration")
        return raw * ACCELERATION_RAD_S2 if raw > 0 else UNLIMITED_ACCEL_RAD_S2

    def _rate_limit(self) -> float:
        raw = self._get("Profile Velocity") or self._get("Velocity Limit")
        return max(raw, 1) * VELOCITY_RAD_S

    def _command_position(self, t: float, counts: int) -> None:
        angle = (counts - self._pos_offset - self._get("Homing Offset")) * POSITION_RAD
        self.plant.command_position(t, angle, self._rate_limit(), self._accel_limit())

    def _reset_to_one_turn(self) -> None:
        """Present Position back into 0..4095 (boot, Position Control Mode, CLEAR)."""
        now = self.clock.now_ns()
        counts = round(self.plant.state(self._t(now)).angle[0] / POSITION_RAD)
        here = counts + self._get("Homing Offset")
        self._pos_offset = (here % 4096) - here

    def _reboot(self) -> None:
        now = self.clock.now_ns()
        if self.torque:
            self.plant.torque_off(self._t(now))
        self._load_defaults(eeprom=False)
        self.hardware_error_bits = 0
        self._voltage_override = self._temperature_override = None
        self._registered = None
        self._reset_to_one_turn()
        self._deaf_until_ns = now + round(BOOT_TIME_S * 1e9)
        self._boot_ns = self._deaf_until_ns
        self._reader.clear()

    def _factory_reset(self, p: bytes, unicast: bool) -> tuple[int, Callable[[], None] | None]:
        option = p[0] if len(p) == 1 else None
        if option not in (0x01, 0x02, 0xFF):
            return sp.ERR_DATA_RANGE, None
        if option == 0xFF and not unicast:
            return 0, None  # e-manual: broadcast reset-all is ignored (firmware v42+)
        if self.torque:
            return sp.ERR_ACCESS, None
        keep = {0x01: ("ID",), 0x02: ("ID", "Baud Rate"), 0xFF: ()}[option]

        def reset() -> None:
            self._load_defaults(eeprom=True, keep=keep)
            self._reset_to_one_turn()

        return 0, reset

    def _clear(self, p: bytes, now: int) -> int:
        if bytes(p) != b"\x01\x44\x58\x4c\x22":
            return sp.ERR_DATA_RANGE
        self._refresh(now)
        if self._get("Moving"):
            return sp.ERR_RESULT_FAIL  # e-manual: only while stopped
        self._reset_to_one_turn()
        return 0

    # -- the watchdog ---------------------------------------------------------------
    def _check_watchdog(self, now: int) -> None:
        if not self._mem[self._watchdog_at]:
            return  # disarmed (the trip's -1 is 0xFF)
        wd = self._get("Bus Watchdog")
        if wd <= 0 or not self.torque:
            return
        deadline = self._last_rx_ns + round(wd * WATCHDOG_S * 1e9)
        if now <= deadline:
            return
        # the servo stops at once (profile taken as 0) and latches the trip
        self.plant.command_velocity(self._t(deadline), 0.0, UNLIMITED_ACCEL_RAD_S2)
        if self.mode == OperatingMode.VELOCITY:
            self._set("Goal Velocity", 0)
        self._set("Bus Watchdog", -1)

    # -- present values -------------------------------------------------------------
    def _refresh(self, now: int) -> None:
        angle, rate, accel, nominal_angle, nominal_rate = self.plant.at(now * 1e-9)
        (
            mode,
            homing,
            moving_threshold,
            torque_enable,
            watchdog,
            goal_velocity,
            profile_accel,
            profile_velocity,
            goal_position,
        ) = self._settings.unpack_from(self._mem, self._settings_at)  # _REFRESH_ITEMS
        torque = torque_enable == 1
        offset = self._pos_offset + homing
        position = round(angle / POSITION_RAD) + offset
        velocity = round(rate / VELOCITY_RAD_S)
        ongoing = False
        status = 0
        # a Bus Watchdog trip ends the profile where it stopped the plate
        tripped = watchdog == -1
        if torque and mode in _POSITION_MODES:
            goal = (goal_position - offset) * POSITION_RAD
            ongoing = abs(nominal_rate) > 1e-9 or (abs(nominal_angle - goal) > 1e-9 and not tripped)
            status |= 0x02 if ongoing else 0
            in_position = abs(goal_position - position) <= 1
            status |= 0x01 if in_position and not ongoing else 0
        elif torque and mode == OperatingMode.VELOCITY:
            ongoing = abs(nominal_rate - goal_velocity * VELOCITY_RAD_S) > 1e-9
        if profile_accel and profile_velocity:
            status |= 0x30
        elif profile_velocity:
            status |= 0x10
        moving = abs(velocity) > moving_threshold or ongoing
        # a small current: friction with the sign of the rate, viscous, and inertia
        amps = (0.03 * math.copysign(1.0, rate) if abs(rate) > 1e-6 else 0.0) + 0.05 * rate
        amps = amps + 0.02 * accel if torque else 0.0
        tick = ((now - self._boot_ns) // 1_000_000) % TICK_MODULUS
        if self._has_current:
            load = round(amps / CURRENT_A)
        else:
            load = round(amps / 1.4 * 100 / LOAD_PERCENT)
        volts = self.supply_voltage if self._voltage_override is None else self._voltage_override
        temp = self.ambient_c if self._temperature_override is None else self._temperature_override
        values = (  # in the order of _PRESENT_ITEMS
            tick,
            int(moving),
            status,
            round(885 * rate / NO_LOAD_SPEED_RAD_S) if torque else 0,
            load,
            velocity,
            _wrap32(position),
            round(nominal_rate / VELOCITY_RAD_S),
            _wrap32(round(nominal_angle / POSITION_RAD) + offset),
            max(0, round(volts * 10)),
            max(0, min(255, round(temp))),
        )
        try:
            packed = self._present.pack(*values)
        except struct.error:  # a value that does not fit: item by item, as _set has it
            for name, value in zip(self._present_names, values, strict=True):
                self._set(name, value)
        else:
            self._mem[self._present_at : self._present_at + len(packed)] = packed
        self._mem[self._hw_error_at] = self.hardware_error_bits


_POSITION_MODES = frozenset(
    {
        OperatingMode.POSITION,
        OperatingMode.EXTENDED_POSITION,
        OperatingMode.CURRENT_BASED_POSITION,
    }
)


def _wrap32(value: int) -> int:
    return (value + 2**31) % 2**32 - 2**31


class ServoBus:
    """Several emulated servos on one half-duplex line, answering in turn.

    Servos answer a broadcast PING in id order and a SYNC/BULK READ in the order of
    the instruction's id list, each after its own Return Delay Time.
    """

    def __init__(self, servos: list[ServoEmulator]) -> None:
        if not servos:
            raise ValueError("a bus needs at least one servo")
        self.servos = list(servos)
        self.clock = servos[0].clock
        #: servos whose cable was cut (see disconnect)
        self.disconnected: list[ServoEmulator] = []

    def receive(self, data: bytes, baud: int | None = None) -> list[Reply]:
        replies: list[Reply] = []
        if all(servo._reader.idle for servo in self.servos):
            # every servo frames the same bytes the same way: frame them once
            reader = sp.PacketReader()
            packets = list(reader.feed(bytes(data)))
            if reader.idle:
                for servo in self.servos:
                    replies.extend(servo.receive_packets(packets, baud))
                if len(replies) < 2:
                    return replies
                return sorted(replies, key=_slot)  # stable: held ones first
        for servo in self.servos:
            replies.extend(servo.receive(data, baud))
        return sorted(replies, key=_slot)

    def update(self) -> None:
        for servo in self.servos:
            servo.update()

    def disconnect(self, servo_id: int) -> ServoEmulator:
        """Cut one servo's cable: it hears nothing more and answers nothing (its own
        Bus Watchdog, if armed, stops it once the silence outlasts it)."""
        servo = self.servo(servo_id)
        self.servos.remove(servo)
        self.disconnected.append(servo)
        return servo

    def servo(self, servo_id: int) -> ServoEmulator:
        for s in self.servos:
            if s.servo_id == servo_id:
                return s
        raise KeyError(f"no emulated servo with id {servo_id}")


def _slot(reply: Reply) -> int:
    return reply.slot


def as_bus(target: ServoEmulator | ServoBus) -> ServoBus:
    return target if isinstance(target, ServoBus) else ServoBus([target])


__all__ = [
    "BOOT_TIME_S",
    "EXTENDED_POSITION_LIMIT",
    "Reply",
    "ServoBus",
    "ServoEmulator",
    "UNLIMITED_ACCEL_RAD_S2",
    "as_bus",
]
