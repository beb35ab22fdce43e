"""The Barrett puck CAN protocol as pure bytes ↔ values functions (no I/O).

Facts from libbarrett (``puck.h``, ``puck_group.h``, ``motor_puck.cpp``,
``motor_puck-inl.h``):

* 11-bit standard IDs ``id = (to & 0x41F) | ((from & 0x1F) << 5)``; bit
  0x400 marks a group. Host node 0, WAM pucks 1–7, F/T sensor 8, safety
  module 10, hand pucks 11–14.
* Groups: 0x400 whole bus, 0x401 / 0x402 packed torques for pucks 1–4 / 5–7,
  0x403 motor-position feedback, 0x404 whole WAM, 0x405 hand, 0x406 property
  replies, 0x407 secondary-encoder feedback.
* GET: DLC 1 ``[prop & 0x7F]``. SET: DLC 6 ``[0x80 | prop, 0, v0, v1, v2, v3]``
  (int32 little-endian). A property reply is a SET-shaped frame (DLC 4 for a
  16-bit, 6 for a 32-bit value) sent to ``(puck << 5) | 0x406``.
* Position feedback: DLC 3 (22-bit two's-complement motor counts, MSB first,
  top two bits of byte 0 unused) or DLC 6 (followed by the joint encoder)
  sent to ``(puck << 5) | 0x403``.
* Packed torques: DLC 8 ``[0x80 | T, …]`` with four 14-bit signed values,
  MSB first, each saturated to ±8191 and floored (DLC 1 + 2n for n < 4).

Malformed input raises :class:`CodecError` (a ``ValueError``) saying what
was wrong, so the adapter can count and log it.
"""

from __future__ import annotations

import math
from typing import Sequence

HOST_ID = 0
NODE_ID_MASK = 0x1F
GROUP_MASK = 0x400
FROM_MASK = 0x3E0
TO_MASK = 0x41F
SET_MASK = 0x80
PROPERTY_MASK = 0x7F

WAM_PUCKS = (1, 2, 3, 4, 5, 6, 7)
FT_SENSOR = 8
SAFETY_MODULE = 10
HAND_PUCKS = (11, 12, 13, 14)

GROUP_WHOLE_BUS = GROUP_MASK | 0
GROUP_LOWER_WAM = GROUP_MASK | 1   # packed torques, pucks 1-4
GROUP_UPPER_WAM = GROUP_MASK | 2   # packed torques, pucks 5-7
GROUP_POSITION = GROUP_MASK | 3    # pucks answer position requests here
GROUP_WAM = GROUP_MASK | 4
GROUP_HAND = GROUP_MASK | 5
GROUP_PROPERTY = GROUP_MASK | 6    # pucks answer ordinary property requests here
GROUP_SECONDARY = GROUP_MASK | 7

STATUS_RESET, STATUS_ERR, STATUS_READY = 0, 1, 2

MAX_PUCK_TORQUE = 8191
POSITION_BITS = 22
POSITION_MIN = -(1 << (POSITION_BITS - 1))
POSITION_MAX = (1 << (POSITION_BITS - 1)) - 1
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1

# Property numbers common to every firmware, and those of motor firmware >= 68.
COMMON_PROPERTIES = {"VERS": 0, "ROLE": 1, "SN": 2, "ID": 3, "ERROR": 4, "STAT": 5}
# M (58): a move target in counts, as a BarrettHand finger takes it (libbarrett src/products/property_list.cpp).
MOTOR_PROPERTIES_V68 = {"MODE": 8, "T": 42, "P": 48, "M": 58, "CTS": 68, "PIDX": 70, "IPNM": 86}
MIN_FIRMWARE = 68


class CodecError(ValueError):
    """A frame that does not follow the puck protocol."""


def property_id(name: str, vers: int | None) -> int:
    """The property number of ``name`` on firmware ``vers`` (``None``: only the common ones).

    >>> property_id("P", 200)
    48
    """
    if name in COMMON_PROPERTIES:
        return COMMON_PROPERTIES[name]
    if name not in MOTOR_PROPERTIES_V68:
        raise KeyError(f"unknown property {name!r}; known: {sorted(COMMON_PROPERTIES) + sorted(MOTOR_PROPERTIES_V68)}")
    if vers is None or vers < MIN_FIRMWARE:
        raise ValueError(f"vers: property {name} is only mapped for firmware >= {MIN_FIRMWARE}, got {vers}")
    return MOTOR_PROPERTIES_V68[name]


# -- identifiers ----------------------------------------------------------------
def encode_bus_id(from_id: int, to_id: int) -> int:
    """The 11-bit CAN ID of a frame from node ``from_id`` to node or group ``to_id``.

    >>> hex(encode_bus_id(3, GROUP_POSITION))
    '0x463'
    """
    return (to_id & TO_MASK) | ((from_id & NODE_ID_MASK) << 5)


def decode_bus_id(bus_id: int) -> tuple[int, int]:
    """``(from_id, to_id)`` of an 11-bit CAN ID; ``to_id`` keeps the group bit."""
    if not 0 <= bus_id <= 0x7FF:
        raise CodecError(f"bus id 0x{bus_id:x} is not an 11-bit identifier")
    return (bus_id & FROM_MASK) >> 5, bus_id & TO_MASK


# -- properties -----------------------------------------------------------------
def encode_get(prop: int) -> bytes:
    """A GET request: DLC 1."""
    _check_prop(prop)
    return bytes([prop & PROPERTY_MASK])


def encode_set(prop: int, value: int) -> bytes:
    """A SET request (and the shape of a property reply): DLC 6, value int32 little-endian."""
    _check_prop(prop)
    if not INT32_MIN <= int(value) <= INT32_MAX:
        raise CodecError(f"value {value} does not fit a signed 32-bit property")
    return bytes([SET_MASK | prop, 0]) + int(value).to_bytes(4, "little", signed=True)


def decode_request(data: bytes) -> tuple[int, int | None]:
    """A request as ``(prop, None)`` for GET or ``(prop, value)`` for SET."""
    data = bytes(data)
    if not data:
        raise CodecError("empty frame: a request needs at least the property byte")
    prop = data[0] & PROPERTY_MASK
    if not data[0] & SET_MASK:
        if len(data) != 1:
            raise CodecError(f"GET of property {prop}: expected DLC 1, got {len(data)}")
        return prop, None
    return decode_property(data)


def decode_property(data: bytes) -> tuple[int, int]:
    """A property reply or SET frame as ``(prop, value)``, sign-extended from its top byte."""
    data = bytes(data)
    if len(data) not in (4, 6):
        raise CodecError(f"property frame: expected DLC 4 or 6, got {len(data)}")
    if not data[0] & SET_MASK:
        raise CodecError("property frame: expected the SET bit in byte 0, got a GET")
    if data[1] != 0:
        raise CodecError(f"property frame: expected byte 1 to be 0, got {data[1]}")
    return data[0] & PROPERTY_MASK, int.from_bytes(data[2:], "little", signed=True)


def _check_prop(prop: int) -> None:
    if not 0 <= int(prop) <= PROPERTY_MASK:
        raise CodecError(f"property {prop} is outside 0..127")


# -- positions ------------------------------------------------------------------
def encode_position(counts: int, secondary: int | None = None) -> bytes:
    """Position feedback: DLC 3 (motor counts) or 6 (plus joint-encoder counts)."""
    out = _encode_22bit(counts, "counts")
    return out if secondary is None else out + _encode_22bit(secondary, "secondary")


def decode_position(data: bytes) -> tuple[int, int | None]:
    """``(counts, secondary or None)`` from a DLC 3 or 6 position frame."""
    data = bytes(data)
    if len(data) == 3:
        return _decode_22bit(data), None
    if len(data) == 6:
        return _decode_22bit(data[:3]), _decode_22bit(data[3:])
    raise CodecError(f"position frame: expected DLC 3 or 6, got {len(data)}")


def _encode_22bit(value: int, name: str) -> bytes:
    value = int(value)
    if not POSITION_MIN <= value <= POSITION_MAX:
        raise CodecError(f"{name}: {value} is outside the 22-bit range {POSITION_MIN}..{POSITION_MAX}")
    return (value & 0x3FFFFF).to_bytes(3, "big")


def _decode_22bit(data: bytes) -> int:
    value = ((data[0] & 0x3F) << 16) | (data[1] << 8) | data[2]
    return value - (1 << POSITION_BITS) if value & 0x200000 else value


# -- packed torques ------------------------------------------------------------
def encode_torques(torques: Sequence[float], prop: int = MOTOR_PROPERTIES_V68["T"]) -> bytes:
    """Packed torques for 1–4 pucks, saturated to ±8191 and floored like libbarrett.

    >>> encode_torques([1, -1, 0, 9000]).hex()
    'aa0007fff0001fff'
    """
    n = len(torques)
    if not 1 <= n <= 4:
        raise CodecError(f"torques: expected 1 to 4 values, got {n}")
    values = [math.floor(min(max(float(v), -MAX_PUCK_TORQUE), MAX_PUCK_TORQUE)) & 0x3FFF for v in torques]
    bits = 0
    for v in values:
        bits = (bits << 14) | v
    n_bytes = 7 if n == 4 else 2 * n
    # Values sit MSB-first right after byte 0; the last partial byte is padded with zeros.
    total_bits = 8 * n_bytes
    payload = (bits << (total_bits - 14 * n)).to_bytes(n_bytes, "big")
    return bytes([SET_MASK | prop]) + payload


def decode_torques(data: bytes) -> tuple[int, list[int]]:
    """``(prop, torques)`` from a packed-torque frame of DLC 3, 5, 7 or 8."""
    data = bytes(data)
    counts = {3: 1, 5: 2, 7: 3, 8: 4}
    if len(data) not in counts:
        raise CodecError(f"torque frame: expected DLC 3, 5, 7 or 8, got {len(data)}")
    if not data[0] & SET_MASK:
        raise CodecError("torque frame: expected the SET bit in byte 0")
    n = counts[len(data)]
    bits = int.from_bytes(data[1:], "big") >> (8 * (len(data) - 1) - 14 * n)
    out = []
    for i in range(n):
        v = (bits >> (14 * (n - 1 - i))) & 0x3FFF
        out.append(v - (1 << 14) if v & 0x2000 else v)
    return data[0] & PROPERTY_MASK, out
