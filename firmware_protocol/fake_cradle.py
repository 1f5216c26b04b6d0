"""A cradle in software on a real pseudo-terminal, for drivers and tests without hardware.

The host opens `port` (a symlink to the pty's slave end) with pyserial exactly as it would open
/dev/ttyUSB0. The cradle answers ID queries and register reads, records every host packet,
hands wheel commands to callbacks and streams status packets for the robots it serves.
`unplug()` closes the pty, so host reads fail like a pulled USB cable; `replug()` opens a new
pty behind the same `port` path.
"""

from __future__ import annotations

import logging
import os
import select
import shutil
import struct
import tempfile
import threading
import time
import tty
from collections.abc import Callable, Iterable
from types import TracebackType

from firmware_protocol import packets as p
from firmware_protocol.codec import encode
from firmware_protocol.packets import Direction, Packet
from firmware_protocol.stream import StreamDecoder

log = logging.getLogger(__name__)

WheelCallback = Callable[[int, int, int, "int | None"], None]

_POLL_S = 0.05  # how often the threads look at the stop flag
_REGISTER_BYTES = 256
# Made-up motor calibration tables (five uint16 RPM values per address) so register reads have
# something to return: right motor at 48 and 58, left motor at 68 and 78.
_MOTOR_TABLES = {
    48: (0, 20, 45, 70, 95),
    58: (120, 145, 170, 195, 220),
    68: (0, 22, 47, 72, 97),
    78: (122, 147, 172, 197, 222),
}


def _default_registers() -> bytearray:
    bank = bytearray(_REGISTER_BYTES)
    for address, values in _MOTOR_TABLES.items():
        bank[address : address + 10] = struct.pack("<5H", *values)
    return bank


class FakeCradle:
    """One cradle serving `ids`; `old_firmware` selects the older wheel/boot packet forms.

    Status reports repeat at `status_hz` per robot for each served robot with a status set;
    `status_hz=None` sends each `set_status` once instead.
    """

    def __init__(
        self,
        ids: Iterable[int] = (1,),
        *,
        old_firmware: bool = False,
        status_hz: float | None = 50.0,
    ) -> None:
        served = tuple(ids)
        p.SetTargetIds(served)  # validates: 1..9 distinct ids 1..16
        if status_hz is not None and status_hz <= 0:
            raise ValueError(f"status_hz = {status_hz} must be positive")
        self.old_firmware = old_firmware
        self.status_hz = status_hz
        self.received: list[Packet] = []
        self.rejected: list[Packet] = []  # host packets of the other firmware variant
        self.tx_dropped = 0  # bytes the host did not read fast enough (pty buffer full)
        self._served = served
        self._frames: dict[int, bytes] = {}  # robot id -> encoded status frame
        self._wheels: dict[int, tuple[int, int, int | None]] = {}
        self._registers: dict[int, bytearray] = {}
        self._callbacks: list[WheelCallback] = []
        self._lock = threading.Lock()  # state above
        self._write_lock = threading.Lock()  # keeps each frame whole on the pty
        self._dir = tempfile.mkdtemp(prefix="maru-cradle-")
        self.port = os.path.join(self._dir, "ttyCRADLE")
        self._master = -1
        self._slave = -1
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._closed = False
        self._plug()

    # -- what a simulated driver feeds in and reads back ------------------------------------

    @property
    def served_ids(self) -> tuple[int, ...]:
        with self._lock:
            return self._served

    def set_status(
        self,
        robot_id: int | p.Status,
        x_px: float = 0.0,
        y_px: float = 0.0,
        heading_deg: float = 0.0,
        battery_mv: int = 3900,
        yaw: float = 0.0,
        pitch: float = 0.0,
        roll: float = 0.0,
        charging: bool = False,
    ) -> None:
        """Set what this robot reports (rounded to the wire's resolution; angles in degrees).

        A ready `Status` packet may be passed instead of the fields. With `status_hz=None` the
        report is sent once, now, instead of being repeated: for a simulator that paces
        reports (and drops them) itself.
        """
        if isinstance(robot_id, p.Status):
            packet = robot_id
        else:
            packet = p.Status(
                robot_id,
                round(x_px),
                round(y_px),
                round(heading_deg),
                round(battery_mv),
                round(yaw * 100),
                round(pitch * 100),
                round(roll * 100),
                charging=bool(charging),
            )
        frame = encode(packet)
        if self.status_hz is None:
            if packet.robot_id in self.served_ids:
                self._write(frame)
            return
        with self._lock:
            self._frames[packet.robot_id] = frame

    def clear_status(self, robot_id: int) -> None:
        """Stop reporting this robot, as when it is switched off or out of radio range."""
        with self._lock:
            self._frames.pop(robot_id, None)

    def on_wheels(self, callback: WheelCallback) -> None:
        """Call `callback(robot_id, right, left, flag)` for each wheel command a served robot gets."""
        with self._lock:
            self._callbacks.append(callback)

    def last_wheels(self, robot_id: int) -> tuple[int, int, int | None] | None:
        """(right, left, flag) of the last wheel command for this robot, or None."""
        with self._lock:
            return self._wheels.get(robot_id)

    def inject(self, raw: bytes) -> None:
        """Send arbitrary bytes to the host (garbage, corrupt frames) between regular packets."""
        self._write(bytes(raw))

    # -- plugging ---------------------------------------------------------------------------

    def unplug(self) -> None:
        """Pull the cable: threads stop, the pty closes, `port` disappears until `replug()`."""
        self._stop_threads()
        with self._write_lock:  # no write may race the close onto a reused descriptor
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1
        if os.path.lexists(self.port):
            os.unlink(self.port)

    def replug(self) -> None:
        """Plug back in: a new pty under the same `port` path, a fresh host-side decoder."""
        if self._master >= 0:
            self.unplug()
        self._plug()

    @property
    def plugged(self) -> bool:
        return self._master >= 0

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.unplug()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> FakeCradle:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------

    def _plug(self) -> None:
        if self._closed:
            raise RuntimeError("this FakeCradle is closed; make a new one")
        master, slave = os.openpty()
        tty.setraw(master)  # no echo, no newline translation: a byte pipe like the USB link
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        link = self.port + ".new"
        os.symlink(os.ttyname(slave), link)
        os.replace(link, self.port)
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._read_loop, args=(master, self._stop), daemon=True,
                             name="fake-cradle-read"),
        ]
        if self.status_hz is not None:
            self._threads.append(
                threading.Thread(target=self._status_loop, args=(self.status_hz, self._stop),
                                 daemon=True, name="fake-cradle-status")
            )
        for thread in self._threads:
            thread.start()

    def _stop_threads(self) -> None:
        self._stop.set()
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        self._threads = []

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            fd = self._master
            if fd < 0:
                return
            try:
                written = os.write(fd, data)
            except BlockingIOError:
                written = 0
            except OSError as exc:
                log.debug("fake cradle write failed: %s", exc)
                return
            self.tx_dropped += len(data) - written

    def _status_loop(self, status_hz: float, stop: threading.Event) -> None:
        period = 1.0 / status_hz
        deadline = time.monotonic()
        while not stop.is_set():
            with self._lock:
                frames = [self._frames[i] for i in self._served if i in self._frames]
            if frames:
                self._write(b"".join(frames))
            deadline += period
            delay = deadline - time.monotonic()
            if delay < -period:  # fell far behind (suspended, overloaded): don't burst
                deadline = time.monotonic()
                delay = 0.0
            stop.wait(max(delay, 0.0))

    def _read_loop(self, fd: int, stop: threading.Event) -> None:
        decoder = StreamDecoder(Direction.TO_CRADLE)
        while not stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], _POLL_S)
                if not ready:
                    continue
                data = os.read(fd, 4096)
            except BlockingIOError:
                continue
            except (OSError, ValueError):
                return  # pty closed under us
            for packet in decoder.feed(data):
                self._handle(packet)

    def _handle(self, packet: Packet) -> None:
        with self._lock:
            self.received.append(packet)
        if isinstance(packet, p.WheelSpeeds | p.BootAll):
            expects_legacy = self.old_firmware
            is_legacy = (packet.flag if isinstance(packet, p.WheelSpeeds) else packet.param) is None
            if is_legacy != expects_legacy:
                log.warning(
                    "fake cradle (%s firmware) ignores %s in the other firmware's form",
                    "older" if expects_legacy else "newer",
                    packet.NAME,
                )
                with self._lock:
                    self.rejected.append(packet)
                return
        if isinstance(packet, p.QueryIds):
            self._write(encode(p.ServedIds(self.served_ids)))
        elif isinstance(packet, p.SetTargetIds):
            with self._lock:
                self._served = packet.ids
        elif isinstance(packet, p.WheelSpeeds):
            self._wheel_command(packet)
        elif isinstance(packet, p.ReadRegister):
            self._read_register(packet)
        elif isinstance(packet, p.WriteRegister):
            with self._lock:
                bank = self._registers.setdefault(packet.robot_id, _default_registers())
                if packet.address + 2 <= _REGISTER_BYTES:
                    bank[packet.address : packet.address + 2] = struct.pack("<H", packet.value)

    def _wheel_command(self, packet: p.WheelSpeeds) -> None:
        with self._lock:
            if packet.robot_id not in self._served:
                return  # the radio only reaches the robots this cradle serves
            self._wheels[packet.robot_id] = (packet.right, packet.left, packet.flag)
            callbacks = list(self._callbacks)
        for callback in callbacks:
            try:
                callback(packet.robot_id, packet.right, packet.left, packet.flag)
            except Exception:
                log.exception("wheel callback failed")

    def _read_register(self, packet: p.ReadRegister) -> None:
        with self._lock:
            if packet.robot_id not in self._served:
                return
            bank = self._registers.setdefault(packet.robot_id, _default_registers())
            data = bytes(bank[packet.address : packet.address + packet.count])
        data = data[: len(data) // 2 * 2]
        values = struct.unpack(f"<{len(data) // 2}H", data)
        self._write(encode(p.RegisterValue(packet.robot_id, packet.address, values)))
