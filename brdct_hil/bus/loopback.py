"""python-can's ``udp_multicast`` bus pinned to this machine and to its own group.

python-can's :class:`~can.interfaces.udp_multicast.UdpMulticastBus` is made for a LAN: it
sends with TTL 1 through the interface of the default route (``eth0``), binds ``INADDR_ANY:port``
and joins on ``INADDR_ANY``. Linux then hands every socket bound to that port the datagrams
of *every* group joined on the host, so two soft-HIL pairs on different groups and one port
hear each other. :class:`LoopbackMulticastBus` is the same bus with a socket that

* sends through ``127.0.0.1`` (``IP_MULTICAST_IF``) with TTL 0 (``IP_MULTICAST_TTL``): a
  datagram never leaves the host, and it is looped back to local members
  (``IP_MULTICAST_LOOP`` 1);
* joins its group on ``127.0.0.1`` only and is bound to the group address, with
  ``IP_MULTICAST_ALL`` 0 on Linux: it receives its own group and nothing else (no other
  group, no unicast to the port, nothing that arrives on another interface).

So it also works in a network namespace that has only ``lo``. The channel must be an IPv4
multicast group (224.0.0.0/4): Linux's ``lo`` carries no IPv6 multicast.
"""

from __future__ import annotations

import ipaddress
import socket
import sys
from typing import Any

import can
from can.interfaces.udp_multicast.bus import SO_TIMESTAMPNS, GeneralPurposeUdpMulticastBus, UdpMulticastBus
from can.interfaces.udp_multicast.utils import is_msgpack_installed

__all__ = ["LOOPBACK_V4", "LoopbackMulticastBus", "check_group", "pin_to_loopback"]

LOOPBACK_V4 = "127.0.0.1"
#: ``IP_MULTICAST_ALL`` of ``<linux/in.h>`` (the socket module names it from Python 3.12 on).
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


def check_group(channel: str) -> str:
    """``channel`` if it is an IPv4 multicast group; else ValueError naming the rule."""
    try:
        addr = ipaddress.ip_address(channel)
    except ValueError:
        raise ValueError(f"{channel!r} is not an IP address: udp_multicast needs an IPv4 multicast group (224.0.0.0/4)") from None
    if addr.version != 4 or not addr.is_multicast:
        raise ValueError(f"{channel} is not an IPv4 multicast group (224.0.0.0/4); the soft-HIL bus stays on loopback, which carries no IPv6 multicast")
    return str(addr)


def pin_to_loopback(sock: socket.socket, group: str, port: int) -> None:
    """Configure an AF_INET datagram socket: send on loopback, TTL 0, receive ``group:port`` only."""
    lo = socket.inet_aton(LOOPBACK_V4)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if hasattr(socket, "SO_REUSEPORT"):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, lo)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    if sys.platform.startswith("linux"):
        sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
    sock.bind((group, port))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + lo)


class _LoopbackGroup(GeneralPurposeUdpMulticastBus):
    """python-can's datagram handler (send, recv with kernel timestamps) on a pinned socket."""

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            pin_to_loopback(sock, self.group, self.port)
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self.timestamp_nanosecond = True
            except OSError:  # not on this OS: python-can falls back to SIOCGSTAMP / the clock
                self.timestamp_nanosecond = False
        except BaseException as exc:  # e.g. OverflowError for a port beyond 65535: never leak the socket
            sock.close()
            if isinstance(exc, OSError):
                raise can.CanInitializationError(f"cannot set up the loopback multicast socket: {exc}") from exc
            raise
        return sock


class LoopbackMulticastBus(UdpMulticastBus):
    """:class:`~can.interfaces.udp_multicast.UdpMulticastBus` on a socket from :func:`pin_to_loopback`.

    The parent's constructor would open python-can's LAN socket (which fails where there is no
    route to the group, e.g. a namespace with only ``lo``), so this one builds the bus itself;
    sending, receiving (python-can's message packing) and shutdown are the parent's.
    """

    def __init__(self, channel: str, port: int = 43113, hop_limit: int = 0, receive_own_messages: bool = False, fd: bool = True,
                 **kwargs: Any) -> None:
        is_msgpack_installed()
        if receive_own_messages:
            raise can.CanInterfaceNotImplementedError("receiving own messages is not yet implemented")
        if hop_limit != 0:
            raise ValueError(f"hop_limit {hop_limit!r}: the bus stays on this machine (TTL 0)")
        group = check_group(channel)
        self._multicast = _LoopbackGroup(group, port, hop_limit=0)  # before BusABC: a failure leaves nothing to shut down
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        can.BusABC.__init__(self, group, **kwargs)
