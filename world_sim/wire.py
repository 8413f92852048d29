"""coverage_interfaces/GnnPacket as raw CDR bytes, without the generated Python message classes.

The lean packet path (``runtime.packet_path = "lean"``) publishes and takes GNN packets serialised:
the wire type is still GnnPacket, so ``topics.py echo``, the bag recorder and ``ros2 topic echo``
decode them as before.  Building a typed message costs a GnnPacket, a Header and a Time object per
packet on each side, and the rosidl converters; these functions replace that with one struct call.

Layout (plain CDR, XCDR1, as Fast DDS writes ROS 2 messages): a 4-byte encapsulation header
(00 01 little endian, 00 00 big endian), then the fields in .msg order, each aligned to its own size
counted from the end of that header; strings are a uint32 length that includes the NUL, then the
bytes; float32[] is a uint32 count, then the floats.

``decode_gnn_packet`` takes bytes from the bus: anything malformed (truncated, a length past the end,
a string without its NUL or not UTF-8, an unknown encapsulation, trailing bytes) raises
``MalformedPacket`` and is never read past its end.  ``encode_gnn_packet`` gives bytes of the same
length as ``rclpy.serialization.serialize_message`` that deserialise to the same GnnPacket (its
padding is zeros, rclpy's is left uninitialised; tests/test_wire.py).

``PacketCodec`` does both for one sender's packets (its frame_id and sender strings known, so every
field sits at a fixed offset) with one precompiled struct: a robot handles ~75 packets per step, and
the general parser's dozen struct calls per packet showed in its profile.  Its ``decode`` hands any
packet that does not fit that layout to ``decode_gnn_packet``, so it accepts and rejects exactly
what that does; ``encode_gnn_packet`` is its ``encode``, with a codec made for the call.
"""
from __future__ import annotations

import struct

import numpy as np

_HEADER_LE, _HEADER_BE = b"\x00\x01\x00\x00", b"\x00\x00\x00\x00"
_ORIGIN = 4                          # CDR alignment counts from the end of the encapsulation header
FRAME_ID = "world"                   # the header frame robot_node stamps its GNN packets with


class MalformedPacket(ValueError):
    """Bytes that are not a serialised GnnPacket."""


class WirePacket:
    """The GnnPacket fields that the robot reads (``check_gnn_packet`` takes this or a typed message)."""
    __slots__ = ("stamp_sec", "stamp_nanosec", "frame_id", "run_id", "sender", "step", "mode", "layer", "hop",
                 "sender_degree", "sender_x_m", "sender_y_m", "features")

    def __init__(self, stamp_sec, stamp_nanosec, frame_id, run_id, sender, step, mode, layer, hop, sender_degree,
                 sender_x_m, sender_y_m, features):
        self.stamp_sec, self.stamp_nanosec, self.frame_id, self.run_id = stamp_sec, stamp_nanosec, frame_id, run_id
        self.sender, self.step, self.mode, self.layer, self.hop = sender, step, mode, layer, hop
        self.sender_degree, self.sender_x_m, self.sender_y_m = sender_degree, sender_x_m, sender_y_m
        self.features = features


def _align(pos: int, n: int) -> int:
    return _ORIGIN + (pos - _ORIGIN + n - 1) // n * n


def _string(buf, pos: int, order: str, what: str) -> tuple[str, int]:
    (n,) = struct.unpack_from(order + "I", buf, pos)
    pos += 4
    if n < 1 or pos + n > len(buf) or buf[pos + n - 1] != 0:
        raise MalformedPacket(f"{what}: length {n} at byte {pos - 4} of {len(buf)}, or no NUL terminator")
    try:
        return bytes(buf[pos:pos + n - 1]).decode("utf-8"), pos + n
    except UnicodeDecodeError as exc:
        raise MalformedPacket(f"{what}: not UTF-8 ({exc.reason})") from None


def decode_gnn_packet(buf) -> WirePacket:
    """Parse serialised GnnPacket bytes (see the module docstring); raises MalformedPacket."""
    head = bytes(buf[:4])
    if head[:2] == _HEADER_LE[:2]:
        order = "<"
    elif head[:2] == _HEADER_BE[:2]:
        order = ">"
    else:
        raise MalformedPacket(f"encapsulation {head.hex()!r}: not plain CDR")
    try:
        sec, nanosec = struct.unpack_from(order + "iI", buf, 4)
        frame_id, pos = _string(buf, 12, order, "header.frame_id")
        pos = _align(pos, 8)
        (run_id,) = struct.unpack_from(order + "Q", buf, pos)
        sender, pos = _string(buf, pos + 8, order, "sender")
        pos = _align(pos, 4)
        step, mode, layer, hop = struct.unpack_from(order + "IBBB", buf, pos)
        pos = _align(pos + 7, 2)
        (degree,) = struct.unpack_from(order + "H", buf, pos)
        pos = _align(pos + 2, 8)
        x, y = struct.unpack_from(order + "dd", buf, pos)
        pos = _align(pos + 16, 4)
        (count,) = struct.unpack_from(order + "I", buf, pos)
    except struct.error:
        raise MalformedPacket(f"truncated: {len(buf)} bytes") from None
    pos += 4
    if len(buf) != pos + 4 * count:
        raise MalformedPacket(f"{count} features need {pos + 4 * count} bytes, the packet has {len(buf)}")
    feats = np.frombuffer(buf, np.dtype(order + "f4"), count, pos).astype(np.float32)
    return WirePacket(sec, nanosec, frame_id, run_id, sender, step, mode, layer, hop, degree, x, y, feats)


def encode_gnn_packet(*, stamp_sec: int, stamp_nanosec: int, frame_id: str, run_id: int, sender: str, step: int,
                      mode: int, layer: int, hop: int, sender_degree: int, sender_x_m: float, sender_y_m: float,
                      features: np.ndarray, order: str = "<") -> bytes:
    """CDR of a GnnPacket, little endian (what serialize_message writes here) unless ``order`` is ">";
    the ranges are the .msg types' (struct.error outside them)."""
    return PacketCodec(frame_id, sender, order).encode(stamp_sec, stamp_nanosec, run_id, step, mode, layer, hop,
                                                       sender_degree, sender_x_m, sender_y_m, features)


class PacketCodec:
    """GnnPackets with this frame_id and sender in this byte order: every field at a fixed offset.

    One struct covers everything before the features: the encapsulation, stamp, both strings (length
    and bytes with the NUL), run id, step, mode, layer, hop, degree, position and the feature count,
    with the alignment padding as pad bytes (written as zeros, skipped when read, as above).
    """

    def __init__(self, frame_id: str, sender: str, order: str = "<"):
        if order not in ("<", ">"):
            raise ValueError(f"order must be '<' or '>', got {order!r}")
        self.frame_id, self.sender = frame_id, sender
        self._frame, self._sender = frame_id.encode("utf-8") + b"\x00", sender.encode("utf-8") + b"\x00"
        fmt, pos = [order + "2s2xiI"], 12

        def put(code: str, size: int, align: int) -> None:
            nonlocal pos
            pad = _align(pos, align) - pos
            fmt.append(f"{pad}x{code}" if pad else code)
            pos += pad + size

        put(f"I{len(self._frame)}s", 4 + len(self._frame), 4)
        put("Q", 8, 8)
        put(f"I{len(self._sender)}s", 4 + len(self._sender), 4)
        put("IBBB", 7, 4)
        put("H", 2, 2)
        put("dd", 16, 8)
        put("I", 4, 4)
        self._struct = struct.Struct("".join(fmt))
        self._prefix = (_HEADER_LE if order == "<" else _HEADER_BE)[:2]
        self._features = np.dtype(order + "f4")

    def decode(self, buf) -> WirePacket:
        """``decode_gnn_packet(buf)``, in one struct call when the packet has this layout."""
        s = self._struct
        if len(buf) >= s.size:
            (head, sec, nanosec, n_frame, frame, run_id, n_sender, sender, step, mode, layer, hop, degree, x, y,
             count) = s.unpack_from(buf)
            if head == self._prefix and frame == self._frame and sender == self._sender \
                    and n_frame == len(frame) and n_sender == len(sender) and len(buf) == s.size + 4 * count:
                # read-only view of the bytes (the consumers copy what they keep)
                feats = np.frombuffer(buf, self._features, count, s.size).astype(np.float32, copy=False)
                return WirePacket(sec, nanosec, self.frame_id, run_id, self.sender, step, mode, layer, hop, degree,
                                  x, y, feats)
        return decode_gnn_packet(buf)

    def encode(self, stamp_sec: int, stamp_nanosec: int, run_id: int, step: int, mode: int, layer: int, hop: int,
               sender_degree: int, sender_x_m: float, sender_y_m: float, features: np.ndarray) -> bytes:
        """The packet's bytes (``encode_gnn_packet`` is this with a codec made for the call)."""
        f = np.ascontiguousarray(features, self._features).reshape(-1)
        return self._struct.pack(self._prefix, stamp_sec, stamp_nanosec, len(self._frame), self._frame, run_id,
                                 len(self._sender), self._sender, step, mode, layer, hop, sender_degree,
                                 sender_x_m, sender_y_m, f.size) + f.tobytes()
