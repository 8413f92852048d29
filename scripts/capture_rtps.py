"""Count DDS (RTPS) packets on network interfaces with a raw packet socket (Linux, needs CAP_NET_RAW).

    python scripts/capture_rtps.py --seconds 10                # every interface but loopback
    python scripts/capture_rtps.py --seconds 10 --iface lo     # loopback only (a positive control)

Every RTPS message starts with the 4 bytes "RTPS" right after the UDP header, so this counts DDS traffic
whatever the ports or domain.  The tests use it to show that the repo's Fast DDS profile keeps every
packet on loopback, and that its writers send no heartbeat with each sample (``submessages``: the RTPS
submessage kinds counted per interface, printed with --kinds).  Last line: key=value counts per interface.
"""
from __future__ import annotations

import argparse
import os
import select
import socket
import struct
import threading
import time
from collections import Counter

ETH_P_ALL = 0x0003
# RTPS 2.x submessage ids (the spec's table 8.13)
SUBMESSAGES = {0x01: "PAD", 0x06: "ACKNACK", 0x07: "HEARTBEAT", 0x08: "GAP", 0x09: "INFO_TS", 0x0C: "INFO_SRC",
               0x0D: "INFO_REPLY_IP4", 0x0E: "INFO_DST", 0x0F: "INFO_REPLY", 0x12: "NACK_FRAG",
               0x13: "HEARTBEAT_FRAG", 0x15: "DATA", 0x16: "DATA_FRAG"}


def interfaces(include_loopback: bool = False) -> list[str]:
    """Interfaces that are up (IFF_UP): a down one carries nothing and cannot be read."""
    names = sorted(os.listdir("/sys/class/net"))
    up = [n for n in names if int(open(f"/sys/class/net/{n}/flags").read(), 16) & 0x1]
    return [n for n in up if include_loopback or n != "lo"]


def _udp_payload(frame: bytes) -> bytes | None:
    """The UDP payload of an Ethernet (or loopback) frame carrying IPv4/IPv6 UDP, else None."""
    if len(frame) < 14:
        return None
    ethertype = struct.unpack("!H", frame[12:14])[0]
    ip = frame[14:]
    if ethertype == 0x0800 and len(ip) >= 20 and ip[9] == 17:                 # IPv4, UDP
        return ip[(ip[0] & 0x0F) * 4 + 8:]
    if ethertype == 0x86DD and len(ip) >= 48 and ip[6] == 17:                 # IPv6, UDP (no ext. headers)
        return ip[48:]
    return None


def _submessages(rtps: bytes):
    """(id, offset) of each submessage of one RTPS message (after its 20-byte header), in order; a
    truncated one ends them."""
    at = 20
    while at + 4 <= len(rtps):
        kind, flags = rtps[at], rtps[at + 1]
        (length,) = struct.unpack_from("<H" if flags & 0x01 else ">H", rtps, at + 2)
        yield kind, at
        if length == 0:          # "up to the end of the message"
            break
        at += 4 + length


def submessage_kinds(rtps: bytes) -> list[str]:
    """The kinds of the submessages of one RTPS message, in order.  Ids outside the table are named by
    their hex value."""
    return [SUBMESSAGES.get(kind, hex(kind)) for kind, _ in _submessages(rtps)]


WRITER_ID_AT = {0x15: 12, 0x07: 8}      # DATA: after extraFlags, octetsToInlineQos, readerId; HEARTBEAT: readerId


def writer_submessages(rtps: bytes) -> list[tuple[str, bytes]]:
    """(kind, writer GUID) of each DATA and HEARTBEAT of one RTPS message: the header's GUID prefix and
    the submessage's writerId (INFO_SRC, which would change the prefix, is not sent between our hosts)."""
    prefix, out = rtps[8:20], []
    for kind, at in _submessages(rtps):
        writer = at + WRITER_ID_AT[kind] if kind in WRITER_ID_AT else None
        if writer is not None and writer + 4 <= len(rtps):
            out.append((SUBMESSAGES[kind], prefix + rtps[writer:writer + 4]))
    return out


class RtpsCapture:
    """Counts RTPS packets per interface in a background thread: ``start()``, then ``stop()`` -> counts."""

    def __init__(self, ifaces: list[str]):
        self.ifaces = ifaces
        self.rtps: Counter = Counter()
        self.frames: Counter = Counter()
        self.submessages: dict[str, Counter] = {name: Counter() for name in ifaces}
        self.writers: dict[str, Counter] = {name: Counter() for name in ifaces}   # (kind, writer GUID)
        self._stop = threading.Event()
        self._socks = []
        for name in ifaces:
            s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(ETH_P_ALL))
            s.bind((name, 0))
            s.setblocking(False)
            self._socks.append((name, s))
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "RtpsCapture":
        self._thread.start()
        return self

    def _run(self):
        socks = {s.fileno(): (name, s) for name, s in self._socks}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(socks), [], [], 0.05)
            for fd in ready:
                name, s = socks[fd]
                while True:
                    try:
                        frame, addr = s.recvfrom(65535)
                    except BlockingIOError:
                        break
                    if addr[2] == socket.PACKET_OUTGOING and name == "lo":
                        continue      # loopback shows each packet twice: count it on the way in
                    self.frames[name] += 1
                    payload = _udp_payload(frame)
                    if payload is not None and payload[:4] == b"RTPS":
                        self.rtps[name] += 1
                        self.submessages[name].update(submessage_kinds(payload))
                        self.writers[name].update(writer_submessages(payload))

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for _, s in self._socks:
            s.close()
        return {name: self.rtps[name] for name in self.ifaces}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--iface", action="append", help="interface (repeatable); default: all but lo")
    ap.add_argument("--kinds", action="store_true", help="also print the RTPS submessage kinds per interface")
    args = ap.parse_args()
    ifaces = args.iface or interfaces()
    cap = RtpsCapture(ifaces).start()
    time.sleep(args.seconds)
    counts = cap.stop()
    if args.kinds:
        for name in ifaces:
            print(name, dict(cap.submessages[name].most_common()))
    print(" ".join(f"rtps_packets_{k}={v}" for k, v in counts.items()) +
          " " + " ".join(f"frames_{k}={cap.frames[k]}" for k in ifaces))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
