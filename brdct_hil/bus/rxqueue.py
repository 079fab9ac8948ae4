"""The receive socket of a node: buffer size, kernel filters and queue-overflow detection.

* **Receive buffer** (``bus.receive_buffer_bytes``, 4 MiB by default): set with ``SO_RCVBUFFORCE``
  where permitted (root / CAP_NET_ADMIN, beyond ``net.core.rmem_max``), else ``SO_RCVBUF``; the size
  the kernel granted is reported. At 1 kHz a node receives about 4 frames a millisecond; a large
  buffer rides out a descheduled process instead of dropping frames.
* **Overflow**: the kernel counts what it dropped because the queue was full (``sk_drops``), read
  with ``SO_MEMINFO`` (no change to python-can's receive path). :meth:`RxQueue.poll` returns the
  frames dropped since the last poll: reported as a receive-queue overflow, the cause of a lost frame.
* **Kernel filters** (SocketCAN): :func:`kernel_filters` turns the frames a node reads into
  python-can ``can_filters`` (exact ID and ID format), so foreign traffic never reaches user space.

Works on every bus with a socket: python-can ``socketcan`` (``bus.socket``) and the loopback
``udp_multicast`` bus (its datagram socket); ``virtual`` has none (then nothing is done).
"""

from __future__ import annotations

import logging
import socket
import struct
from collections.abc import Iterable
from typing import Any

__all__ = ["RxQueue", "bus_socket", "kernel_filters"]

LOG = logging.getLogger(__name__)

SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
SO_MEMINFO = 55  # linux/sock_diag: u32 sk_meminfo[SK_MEMINFO_VARS]
_SK_MEMINFO_DROPS = 8
_SK_MEMINFO_VARS = 9


def bus_socket(bus: Any) -> socket.socket | None:
    """The receive socket of a python-can bus, or None (``virtual``)."""
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        return sock
    multicast = getattr(bus, "_multicast", None)  # python-can udp_multicast's GeneralPurposeUdpMulticastBus
    sock = getattr(multicast, "_socket", None)
    return sock if isinstance(sock, socket.socket) else None


def kernel_filters(frames: Iterable[tuple[int, bool]]) -> list[dict[str, Any]]:
    """python-can ``can_filters`` that pass exactly these (ID, extended) frames (SocketCAN applies them in the kernel)."""
    return [{"can_id": fid, "can_mask": 0x1FFFFFFF if ext else 0x7FF, "extended": ext} for fid, ext in sorted(set(frames))]


class RxQueue:
    """Receive-buffer size and kernel drop count of one socket (all no-ops without a socket)."""

    def __init__(self, sock: socket.socket | None, buffer_bytes: int | None = None) -> None:
        self.sock = sock
        self.buffer_bytes: int | None = None  # what the kernel granted (Linux reports twice the request)
        self.drops = 0  # frames the kernel dropped on a full queue since open
        self._base: int | None = None
        if sock is None:
            return
        if buffer_bytes:
            self._set_buffer(buffer_bytes)
        try:
            self.buffer_bytes = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        except OSError:
            self.buffer_bytes = None
        self._base = self._kernel_drops()

    def _set_buffer(self, size: int) -> None:
        assert self.sock is not None
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, size)
                return
            except OSError:
                continue
        LOG.warning("receive buffer of %d bytes refused; the kernel default stays", size)

    def _kernel_drops(self) -> int | None:
        try:
            raw = self.sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * _SK_MEMINFO_VARS)  # type: ignore[union-attr]
        except (OSError, AttributeError):
            return None
        return struct.unpack(f"{len(raw) // 4}I", raw[: len(raw) // 4 * 4])[_SK_MEMINFO_DROPS]

    def poll(self) -> int:
        """Frames the kernel dropped (receive queue full) since the last poll; 0 when unknown."""
        if self._base is None:
            return 0
        now = self._kernel_drops()
        if now is None:
            return 0
        new = (now - self._base) - self.drops
        self.drops = now - self._base
        return max(new, 0)

    def stats(self) -> dict[str, Any]:
        return {"receive_buffer_bytes": self.buffer_bytes, "overflow_drops": self.drops, "detect": self._base is not None}
