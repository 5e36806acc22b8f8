"""
Little-endian CDR written straight from Python values: what the node publishes as ready bytes.

rclpy serializes a message of many points field by field in Python; the adapters that publish
large messages (``trajectory``, ``modes``) write their CDR with these instead, and the tests
check that rclpy deserializes the bytes to the message the adapter's object form builds.
"""
from __future__ import annotations

import functools
import struct

CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little endian


class Writer:
    """Little-endian CDR with alignment relative to the end of the encapsulation header."""

    def __init__(self):
        self.parts = [CDR_LE]
        self.size = 0

    def align(self, n: int) -> None:
        pad = (-self.size) % n
        if pad:
            self.parts.append(b"\x00" * pad)
            self.size += pad

    def raw(self, data: bytes, alignment: int) -> None:
        self.align(alignment)
        self.parts.append(data)
        self.size += len(data)

    def u32(self, value: int) -> None:
        self.raw(struct.pack("<I", value), 4)

    def getvalue(self) -> bytes:
        return b"".join(self.parts)


@functools.lru_cache(maxsize=65536)
def string_block(text: str) -> bytes:
    """Return the CDR string of text at a 4-aligned offset, zero-padded to the next field."""
    data = text.encode() + b"\x00"
    return struct.pack("<I", len(data)) + data + b"\x00" * (-len(data) % 4)
