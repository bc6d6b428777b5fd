"""The fake I2C bus: smbus2 compatibility, kernel-like errors, wire timing, faults."""

from __future__ import annotations

import errno
import inspect

import pytest
import smbus2
from smbus2 import i2c_msg

from common.clock import VirtualClock
from drivers.mock.fake_i2c import FakeSMBus
from drivers.mock.fake_i2c_chip import RegisterChip
from drivers.mock.fake_i2c_script import ScriptedSMBus


class Memory(RegisterChip):
    """A 256-byte register file: the simplest target, for testing the bus itself."""

    def __init__(self, clock) -> None:
        super().__init__(clock)
        self.regs = bytearray(range(256))

    def read_register(self, register: int) -> int:
        return self.regs[register]

    def write_register(self, register: int, value: int) -> None:
        self.regs[register] = value


@pytest.fixture
def clock() -> VirtualClock:
    return VirtualClock()


@pytest.fixture
def bus(clock: VirtualClock) -> FakeSMBus:
    b = FakeSMBus(1, clock, record=True)
    b.attach(0x50, Memory(clock))
    return b


METHODS = [
    "read_byte_data",
    "write_byte_data",
    "read_word_data",
    "write_word_data",
    "read_i2c_block_data",
    "write_i2c_block_data",
    "read_byte",
    "i2c_rdwr",
    "close",
]


@pytest.mark.parametrize("method", METHODS)
def test_methods_have_smbus2_signatures(method: str) -> None:
    real = list(inspect.signature(getattr(smbus2.SMBus, method)).parameters)
    fake = list(inspect.signature(getattr(FakeSMBus, method)).parameters)
    assert fake == real


def test_name_and_context_manager(clock: VirtualClock) -> None:
    with FakeSMBus(3, clock) as b:
        assert b.name == "/dev/i2c-3 (simulated)"
    with pytest.raises(OSError):
        b.read_byte_data(0x50, 0)


def test_absent_address_is_a_remote_io_error_like_the_kernel(bus: FakeSMBus) -> None:
    with pytest.raises(OSError) as exc:
        bus.read_byte_data(0x51, 0x00)
    assert exc.value.errno == 121 == errno.EREMOTEIO
    assert exc.value.strerror == "Remote I/O error"
    with pytest.raises(OSError, match="Remote I/O"):
        bus.i2c_rdwr(i2c_msg.write(0x51, [0]), i2c_msg.read(0x51, 4))


def test_register_access_and_auto_increment(bus: FakeSMBus) -> None:
    assert bus.read_byte_data(0x50, 0x10) == 0x10
    bus.write_byte_data(0x50, 0x10, 0xAB)
    assert bus.read_i2c_block_data(0x50, 0x0F, 3) == [0x0F, 0xAB, 0x11]
    bus.write_i2c_block_data(0x50, 0x20, [1, 2, 3])
    assert bus.read_i2c_block_data(0x50, 0x20, 3) == [1, 2, 3]
    assert bus.read_word_data(0x50, 0x20) == 0x0201  # SMBus words are little-endian
    with pytest.raises(ValueError, match="32 bytes"):
        bus.read_i2c_block_data(0x50, 0, 33)
    with pytest.raises(ValueError, match="not a byte"):
        bus.write_byte_data(0x50, 0, 256)


def test_i2c_rdwr_fills_real_smbus2_messages(bus: FakeSMBus) -> None:
    write, read = i2c_msg.write(0x50, [0xF0]), i2c_msg.read(0x50, 40)
    bus.i2c_rdwr(write, read)
    expected = [(0xF0 + i) & 0xFF for i in range(40)]  # wraps past 0xFF
    assert list(read) == expected
    assert bytes(read) == bytes(expected)
    bus.i2c_rdwr(i2c_msg.write(0x50, [0x05, 9, 8]))  # a write of pointer + data
    assert bus.read_i2c_block_data(0x50, 0x05, 2) == [9, 8]
    kinds = [(op.method, op.kind, op.register, len(op.data)) for op in bus.log]
    assert kinds[0] == ("i2c_rdwr", "read", 0xF0, 40)
    assert kinds[1] == ("i2c_rdwr", "write", 0x05, 2)


def test_each_transaction_advances_the_clock_by_its_wire_time(
    bus: FakeSMBus, clock: VirtualClock
) -> None:
    # read_byte_data: S addr+W reg Sr addr+R data P = 4 bytes * 9 + 2 starts + 1 stop
    bus.read_byte_data(0x50, 0)
    assert clock.now_ns() == 97_500 and bus.bytes_transferred == 4
    # write_byte_data: S addr reg value P = 3 * 9 + 1 + 1 = 29 bits
    bus.write_byte_data(0x50, 0, 1)
    assert clock.now_ns() == 97_500 + 72_500 and bus.bytes_transferred == 7
    # a 320-byte FIFO burst: 1 + 1 + 1 + 320 bytes, 2 starts, 1 stop
    t = clock.now_ns()
    bus.i2c_rdwr(i2c_msg.write(0x50, [0]), i2c_msg.read(0x50, 320))
    assert clock.now_ns() - t == round((323 * 9 + 3) * 1e9 / 400e3)
    assert bus.transactions == 3
    assert bus.wire_time_ns == clock.now_ns()


def test_fault_injection_targets_the_next_transactions(bus: FakeSMBus, clock) -> None:
    bus.attach(0x51, Memory(clock))
    bus.fail_next(2, errno.EIO, address=0x50)
    assert bus.read_byte_data(0x51, 1) == 1  # other address unaffected
    for _ in range(2):
        with pytest.raises(OSError) as exc:
            bus.read_byte_data(0x50, 1)
        assert exc.value.errno == errno.EIO
    assert bus.read_byte_data(0x50, 1) == 1


def test_two_devices_are_independent(clock: VirtualClock) -> None:
    bus = FakeSMBus(1, clock)
    a, b = Memory(clock), Memory(clock)
    bus.attach(0x68, a)
    bus.attach(0x69, b)
    bus.write_byte_data(0x69, 0x00, 0x77)
    assert (a.regs[0], b.regs[0]) == (0x00, 0x77)
    assert bus.addresses == [0x68, 0x69]
    with pytest.raises(ValueError, match="already attached"):
        bus.attach(0x68, Memory(clock))


def test_scripted_bus_checks_every_exchange() -> None:
    script = [("r", 0x68, 0x75, [0x47]), ("w", 0x68, 0x11, [0x01]), ("burst", 0x68, 0x30, b"ab")]
    with ScriptedSMBus(script) as bus:
        assert bus.read_byte_data(0x68, 0x75) == 0x47
        bus.write_byte_data(0x68, 0x11, 0x01)
        read = i2c_msg.read(0x68, 2)
        bus.i2c_rdwr(i2c_msg.write(0x68, [0x30]), read)
        assert bytes(read) == b"ab"
    bus = ScriptedSMBus(script)
    with pytest.raises(AssertionError, match="expected \\(r 0x68 reg 0x75"):
        bus.read_byte_data(0x68, 0x76)
    bus = ScriptedSMBus(script)
    bus.read_byte_data(0x68, 0x75)
    with pytest.raises(AssertionError, match="expected \\(w 0x68 reg 0x11: 01\\)"):
        bus.write_byte_data(0x68, 0x11, 0x02)
    with pytest.raises(AssertionError, match="never happened"):
        ScriptedSMBus(script).assert_done()
