"""A serial line for a simulated device: a pseudo-terminal, the device on its master side.

The host opens the other side, ``/dev/pts/N``, by path exactly as it opens a USB CDC or UART device
(`mavgimbal.link.SerialTransport`, through pyserial): the backend code, its transport and the
bytes are those of `mavgimbal run` on hardware. The line is raw (`tty.setraw`, POSIX termios: no
echo, no line editing, no CR/LF translation), as pyserial also sets it, so every byte arrives as it
was written.

`PtyDeviceEnd` is the device's end in the shape the simulated devices read (`inbox`, `write`,
`closed`, like `mavgimbal.link.MemoryTransport`): `inbox` is what has arrived so far, taken from the
master without blocking whenever it is looked at, so a device serviced by the simulation's loop sees
what the host wrote up to that moment. The slave side stays open here as well, so the master never
reports a hang-up while the host closes and re-opens its side.
"""

from __future__ import annotations

import errno
import os
import tty

_READ_CHUNK = 65536


class PtyDeviceEnd:
    """The device side of a raw pseudo-terminal; `path` is the tty the host opens."""

    peer = None  # no in-memory peer: the other end is the host's serial device

    def __init__(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        self.description = f"pseudo-terminal {self.path} (device end)"
        self._inbox = bytearray()
        self.closed = False
        self.dropped_bytes = 0  # written while the host was not reading and the tty's buffer was full

    @property
    def inbox(self) -> bytearray:
        """What the host has written and the device not yet taken (clear it once taken)."""
        if not self.closed:
            try:
                while True:
                    data = os.read(self._master, _READ_CHUNK)
                    self._inbox += data
                    if len(data) < _READ_CHUNK:
                        break
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:  # EIO: no host side open at this moment
                if exc.errno != errno.EIO:
                    raise
        return self._inbox

    def read(self) -> bytes:
        if self.closed:
            raise OSError(errno.EBADF, "pseudo-terminal closed")
        data = bytes(self.inbox)
        self._inbox.clear()
        return data

    def write(self, data: bytes) -> None:
        if self.closed:
            raise OSError(errno.EBADF, "pseudo-terminal closed")
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except (BlockingIOError, InterruptedError):
                self.dropped_bytes += len(view)  # a UART overruns the same way when nobody reads
                return
            view = view[n:]

    def reopen(self) -> None:
        if self.closed:
            raise OSError(errno.EBADF, "pseudo-terminal closed for good")

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
