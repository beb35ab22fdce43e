"""The puck protocol codec against hand-built frames (libbarrett layouts), round trips and malformed input."""

import pytest
from hypothesis import given, strategies as st

from drivers.wam import codec
from drivers.wam.codec import CodecError


def test_bus_ids_follow_libbarrett():
    assert codec.encode_bus_id(0, 3) == 0x003                     # host -> puck 3
    assert codec.encode_bus_id(3, codec.GROUP_POSITION) == 0x463  # puck 3 -> position group
    assert codec.encode_bus_id(5, codec.GROUP_PROPERTY) == 0x4A6  # puck 5 -> property replies
    assert codec.encode_bus_id(0, codec.GROUP_WAM) == 0x404
    assert codec.decode_bus_id(0x4A6) == (5, 0x406)
    assert codec.decode_bus_id(0x00B) == (0, 11)


def test_bus_id_outside_11_bits_is_rejected():
    with pytest.raises(CodecError, match="11-bit"):
        codec.decode_bus_id(0x800)


def test_get_and_set_frames():
    assert codec.encode_get(48) == bytes([0x30])
    assert codec.encode_set(5, 2) == bytes([0x85, 0x00, 0x02, 0x00, 0x00, 0x00])
    assert codec.encode_set(48, -2) == bytes([0xB0, 0x00, 0xFE, 0xFF, 0xFF, 0xFF])
    assert codec.decode_request(bytes([0x30])) == (48, None)
    assert codec.decode_request(bytes([0x85, 0, 2, 0, 0, 0])) == (5, 2)


@pytest.mark.parametrize("data, expected", [
    (bytes([0x80 | 68, 0, 0x00, 0x10, 0x00, 0x00]), (68, 4096)),       # CTS = 4096, 32-bit reply
    (bytes([0x80 | 4, 0, 0xFF, 0xFF, 0xFF, 0xFF]), (4, -1)),           # sign extension, 32-bit
    (bytes([0x80 | 1, 0, 0x34, 0x12]), (1, 0x1234)),                   # 16-bit reply
    (bytes([0x80 | 1, 0, 0xFE, 0xFF]), (1, -2)),                       # sign extension, 16-bit
])
def test_property_replies(data, expected):
    assert codec.decode_property(data) == expected


@pytest.mark.parametrize("data, expected", [
    (bytes([0x00, 0x00, 0x01]), 1),
    (bytes([0x3F, 0xFF, 0xFF]), -1),
    (bytes([0xFF, 0xFF, 0xFF]), -1),          # the top two bits of byte 0 are not part of the value
    (bytes([0x20, 0x00, 0x00]), -(1 << 21)),  # most negative 22-bit value
    (bytes([0x1F, 0xFF, 0xFF]), (1 << 21) - 1),
    (bytes([0x01, 0x02, 0x03]), 0x010203),
])
def test_position_frames_sign_extend_22_bits(data, expected):
    assert codec.decode_position(data) == (expected, None)


def test_position_with_joint_encoder():
    data = codec.encode_position(-5, 1000)
    assert data == bytes([0x3F, 0xFF, 0xFB, 0x00, 0x03, 0xE8])
    assert codec.decode_position(data) == (-5, 1000)


def test_position_out_of_22_bit_range_is_rejected():
    with pytest.raises(CodecError, match="22-bit"):
        codec.encode_position(1 << 21)


def test_packed_torques_hand_built():
    # layout ATPPPPPP AAAAAAaa aaaaaaBB BBBBbbbb bbbbCCCC CCcccccc ccDDDDDD dddddddd with T = 42 (0xAA)
    assert codec.encode_torques([1, -1, 0, 8191]) == bytes([0xAA, 0x00, 0x07, 0xFF, 0xF0, 0x00, 0x1F, 0xFF])
    assert codec.decode_torques(bytes([0xAA, 0x00, 0x07, 0xFF, 0xF0, 0x00, 0x1F, 0xFF])) == (42, [1, -1, 0, 8191])


def test_packed_torques_saturate_and_floor():
    _, values = codec.decode_torques(codec.encode_torques([9000, -9000, -0.5, 2.7]))
    assert values == [8191, -8191, -1, 2]


@pytest.mark.parametrize("n, dlc", [(1, 3), (2, 5), (3, 7), (4, 8)])
def test_packed_torques_dlc(n, dlc):
    data = codec.encode_torques(list(range(-n, 0)))
    assert len(data) == dlc
    assert codec.decode_torques(data) == (42, list(range(-n, 0)))


@pytest.mark.parametrize("fn, data, match", [
    (codec.decode_position, bytes(2), "DLC 3 or 6"),
    (codec.decode_position, bytes(8), "DLC 3 or 6"),
    (codec.decode_property, bytes([0x05, 0, 0, 0, 0, 0]), "SET bit"),
    (codec.decode_property, bytes([0x85, 1, 0, 0, 0, 0]), "byte 1"),
    (codec.decode_property, bytes([0x85, 0, 0]), "DLC 4 or 6"),
    (codec.decode_request, bytes([0x05, 0]), "GET of property 5"),
    (codec.decode_request, b"", "empty"),
    (codec.decode_torques, bytes([0xAA, 0, 0, 0]), "DLC 3, 5, 7 or 8"),
    (codec.decode_torques, bytes([0x2A, 0, 0]), "SET bit"),
])
def test_malformed_frames_raise_codec_error(fn, data, match):
    with pytest.raises(CodecError, match=match):
        fn(data)


def test_property_numbers_need_known_firmware():
    assert codec.property_id("VERS", None) == 0
    assert codec.property_id("STAT", None) == 5
    assert [codec.property_id(n, 200) for n in ("MODE", "T", "P", "CTS", "PIDX", "IPNM")] == [8, 42, 48, 68, 70, 86]
    with pytest.raises(ValueError, match="firmware >= 68"):
        codec.property_id("P", 60)
    with pytest.raises(KeyError, match="unknown property"):
        codec.property_id("NOPE", 200)


@given(st.integers(codec.POSITION_MIN, codec.POSITION_MAX), st.integers(codec.POSITION_MIN, codec.POSITION_MAX))
def test_position_round_trip(counts, secondary):
    assert codec.decode_position(codec.encode_position(counts)) == (counts, None)
    assert codec.decode_position(codec.encode_position(counts, secondary)) == (counts, secondary)


@given(st.integers(0, 127), st.integers(codec.INT32_MIN, codec.INT32_MAX))
def test_property_round_trip(prop, value):
    assert codec.decode_property(codec.encode_set(prop, value)) == (prop, value)


@given(st.lists(st.integers(-codec.MAX_PUCK_TORQUE, codec.MAX_PUCK_TORQUE), min_size=1, max_size=4))
def test_torque_round_trip(values):
    assert codec.decode_torques(codec.encode_torques(values)) == (42, values)
