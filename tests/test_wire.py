"""world_sim/wire.py: GnnPacket as raw CDR, against rclpy's own serialisation, and on hostile bytes."""
import array
import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from coverage_interfaces.msg import GnnPacket
from world_sim.wire import MalformedPacket, PacketCodec, decode_gnn_packet, encode_gnn_packet


def _fields(rng, i):
    n = int(rng.integers(0, 40))
    return dict(stamp_sec=int(rng.integers(-2**31, 2**31)), stamp_nanosec=int(rng.integers(0, 2**32)),
                frame_id=["world", "", "w" * int(rng.integers(1, 9)), "wörld"][i % 4],
                run_id=int(rng.integers(0, 2**63)), sender="robot_" + "7" * int(rng.integers(0, 12)),
                step=int(rng.integers(0, 2**32)), mode=int(rng.integers(0, 256)), layer=int(rng.integers(0, 256)),
                hop=int(rng.integers(0, 256)), sender_degree=int(rng.integers(0, 2**16)),
                sender_x_m=float(rng.standard_normal() * 1e3), sender_y_m=float(rng.standard_normal()),
                features=rng.standard_normal(n).astype(np.float32))


def _typed(f):
    m = GnnPacket(run_id=f["run_id"], sender=f["sender"], step=f["step"], mode=f["mode"], layer=f["layer"],
                  hop=f["hop"], sender_degree=f["sender_degree"], sender_x_m=f["sender_x_m"],
                  sender_y_m=f["sender_y_m"])
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = f["stamp_sec"], f["stamp_nanosec"], f["frame_id"]
    m.features = array.array("f", f["features"].tobytes())
    return m


def _same(decoded, f):
    for k, v in f.items():
        got = getattr(decoded, k)
        if k == "features":
            assert got.dtype == np.float32 and got.tobytes() == v.tobytes(), k
        else:
            assert got == v and type(got) is type(v), (k, got, v)


def test_encode_and_decode_agree_with_rclpy_serialisation_field_for_field():
    rng = np.random.default_rng(0)
    for i in range(200):
        f = _fields(rng, i)
        ours, theirs = encode_gnn_packet(**f), serialize_message(_typed(f))
        assert len(ours) == len(theirs)          # the padding bytes rclpy leaves uninitialised, so not ==
        assert deserialize_message(ours, GnnPacket) == _typed(f)
        _same(decode_gnn_packet(theirs), f)
        _same(decode_gnn_packet(ours), f)


def test_big_endian_senders_decode_to_the_same_fields():
    rng = np.random.default_rng(1)
    for i in range(40):
        f = _fields(rng, i)
        be = encode_gnn_packet(**f, order=">")
        assert be[:2] == b"\x00\x00"
        assert deserialize_message(be, GnnPacket) == _typed(f)      # Fast CDR reads it the same way
        _same(decode_gnn_packet(be), f)


def test_every_truncation_and_trailing_bytes_are_malformed_never_another_error():
    f = _fields(np.random.default_rng(2), 0)
    good = encode_gnn_packet(**f)
    for cut in range(len(good)):
        with pytest.raises(MalformedPacket):
            decode_gnn_packet(good[:cut])
    with pytest.raises(MalformedPacket):
        decode_gnn_packet(good + b"\x00\x00\x00\x00")


def test_hostile_lengths_encodings_and_strings_are_malformed():
    f = dict(_fields(np.random.default_rng(3), 0), frame_id="world", sender="robot_1",
             features=np.ones(4, np.float32))
    good = bytearray(encode_gnn_packet(**f))
    count_at = len(good) - 4 * 4 - 4
    for count in (5, 2**32 - 1, 2**30):                  # more features than bytes, up to a 16 GiB claim
        bad = bytearray(good)
        bad[count_at:count_at + 4] = struct.pack("<I", count)
        with pytest.raises(MalformedPacket, match="features need"):
            decode_gnn_packet(bytes(bad))
    for head in (b"\x00\x06\x00\x00", b"\x00\x07\x00\x00", b"\xff\xff\x00\x00"):   # XCDR2, garbage
        with pytest.raises(MalformedPacket, match="encapsulation"):
            decode_gnn_packet(head + bytes(good[4:]))
    frame_len_at = 12
    for n in (0, 2**32 - 1, 1000):                       # frame_id length: zero, huge, past the end
        bad = bytearray(good)
        bad[frame_len_at:frame_len_at + 4] = struct.pack("<I", n)
        with pytest.raises(MalformedPacket):
            decode_gnn_packet(bytes(bad))
    no_nul = bytearray(good)
    no_nul[16 + 5] = ord("x")                            # "world" + NUL -> "worldx"
    with pytest.raises(MalformedPacket, match="NUL"):
        decode_gnn_packet(bytes(no_nul))
    sender_at = bytes(good).index(b"robot_1")
    not_utf8 = bytearray(good)
    not_utf8[sender_at] = 0xff
    with pytest.raises(MalformedPacket, match="UTF-8"):
        decode_gnn_packet(bytes(not_utf8))


def test_random_bit_flips_decode_or_raise_malformed():
    rng = np.random.default_rng(4)
    good = encode_gnn_packet(**_fields(rng, 1))
    for _ in range(3000):
        bad = bytearray(good)
        for k in rng.integers(0, len(bad), size=int(rng.integers(1, 4))):
            bad[k] ^= 1 << int(rng.integers(0, 8))
        try:
            decode_gnn_packet(bytes(bad))
        except MalformedPacket:
            pass


# -- PacketCodec: one sender's layout, one struct call ---------------------------------------------------
def _outcome(decode, buf):
    """The decoded fields (repr: a flipped bit can make a NaN), or the MalformedPacket message."""
    try:
        p = decode(buf)
    except MalformedPacket as exc:
        return ("malformed", str(exc))
    return tuple(getattr(p, k).tobytes() if k == "features" else (type(getattr(p, k)), repr(getattr(p, k)))
                 for k in p.__slots__)


def test_the_codec_writes_the_general_encoders_bytes_for_its_sender():
    rng = np.random.default_rng(5)
    for i in range(200):
        f = _fields(rng, i)
        codec = PacketCodec(f["frame_id"], f["sender"])
        ours = codec.encode(f["stamp_sec"], f["stamp_nanosec"], f["run_id"], f["step"], f["mode"], f["layer"],
                            f["hop"], f["sender_degree"], f["sender_x_m"], f["sender_y_m"], f["features"])
        assert ours == encode_gnn_packet(**f)
        _same(codec.decode(ours), f)
        _same(codec.decode(serialize_message(_typed(f))), f)          # rclpy's padding is not read


def test_the_codec_accepts_and_rejects_exactly_what_the_general_decoder_does():
    """Every truncation, trailing bytes, 3000 random bit flips, other senders and frames, big endian:
    the codec's fast layout either gives the general decoder's fields or hands the bytes to it."""
    rng = np.random.default_rng(6)
    f = dict(_fields(rng, 0), frame_id="world", sender="robot_12", features=rng.standard_normal(9).astype(np.float32))
    codec = PacketCodec("world", "robot_12")
    good = encode_gnn_packet(**f)
    cases = [good[:cut] for cut in range(len(good))] + [good + b"\x00" * 4, encode_gnn_packet(**f, order=">")]
    cases += [encode_gnn_packet(**dict(f, sender=s, frame_id=w)) for s in ("robot_1", "robot_123", "robot_13")
              for w in ("world", "", "worlds")]
    for _ in range(3000):
        bad = bytearray(good)
        for k in rng.integers(0, len(bad), size=int(rng.integers(1, 4))):
            bad[k] ^= 1 << int(rng.integers(0, 8))
        cases.append(bytes(bad))
    for buf in cases:
        assert _outcome(codec.decode, buf) == _outcome(decode_gnn_packet, buf)
    assert sum(_outcome(codec.decode, b)[0] == "malformed" for b in cases) > len(good)   # the test bites
