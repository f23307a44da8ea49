"""CRC-8 SAE J1850, the CRC of AUTOSAR E2E Profile 1 (Crc_CalculateCRC8).

Parameters: width 8, polynomial 0x1D, initial value 0xFF, no reflection,
final XOR 0xFF. Check value for b"123456789" is 0x4B.
"""

from __future__ import annotations

POLY = 0x1D
INIT = 0xFF
XOR_OUT = 0xFF


def _build_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


# Built once at import; each lookup replaces eight shift/XOR steps.
_TABLE = _build_table()


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850 of `data` (bytes, bytearray or memoryview)."""
    crc = INIT
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc ^ XOR_OUT
