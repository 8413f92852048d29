"""discovery_probe's drop counter: datagrams the kernel dropped at a full socket, read from /proc/net/udp
and attributed to the participant's discovery port (the even one of a port pair) or its user-data port."""
import socket

from scripts.discovery_probe import udp_drops


def _pair() -> tuple[socket.socket, socket.socket]:
    for port in range(40000, 60000, 2):
        a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            a.bind(("127.0.0.1", port))
            b.bind(("127.0.0.1", port + 1))
            return a, b
        except OSError:
            a.close()
            b.close()
    raise RuntimeError("no free pair of UDP ports")


def test_drops_at_a_full_discovery_port_are_counted_there():
    meta, user = _pair()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        meta.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)     # the kernel's minimum, about
        ports = {meta.getsockname()[1], user.getsockname()[1]}
        assert udp_drops(ports) == {"discovery_port": 0, "user_port": 0, "other": 0}
        for _ in range(500):                                            # nobody reads: the buffer fills
            sender.sendto(b"x" * 1000, meta.getsockname())
        sender.sendto(b"y", user.getsockname())                        # one that fits
        drops = udp_drops(ports)
        assert drops["discovery_port"] > 0 and drops["user_port"] == 0 and drops["other"] == 0, drops
        assert user.recv(10) == b"y"
    finally:
        for s in (meta, user, sender):
            s.close()
