import random

import pytest

from canwire.crc8 import crc8_sae_j1850


def crc8_bitwise(data: bytes) -> int:
    """Reference: shift one bit at a time, no table."""
    crc = 0xFF
    for byte in data:
        for i in range(7, -1, -1):
            top = ((crc >> 7) ^ (byte >> i)) & 1
            crc = (crc << 1) & 0xFF
            if top:
                crc ^= 0x1D
    return crc ^ 0xFF


def test_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B


# AUTOSAR SWS_CRCLibrary, 8-bit SAE J1850 test vectors.
@pytest.mark.parametrize(
    "data, expected",
    [
        (bytes.fromhex("00000000"), 0x59),
        (bytes.fromhex("F20183"), 0x37),
        (bytes.fromhex("0FAA0055"), 0x79),
        (bytes.fromhex("00FF5511"), 0xB8),
        (bytes.fromhex("332255AABBCCDDEEFF"), 0xCB),
        (bytes.fromhex("926B55"), 0x8C),
        (bytes.fromhex("FFFFFFFF"), 0x74),
    ],
)
def test_autosar_vectors(data: bytes, expected: int) -> None:
    assert crc8_sae_j1850(data) == expected
    assert crc8_bitwise(data) == expected


def test_empty_input_is_init_xor_out() -> None:
    assert crc8_sae_j1850(b"") == 0x00


def test_accepts_bytearray_and_memoryview() -> None:
    data = bytes.fromhex("F20183")
    assert crc8_sae_j1850(bytearray(data)) == 0x37
    assert crc8_sae_j1850(memoryview(data)) == 0x37


def test_table_agrees_with_bitwise_on_random_data() -> None:
    rng = random.Random(1850)
    for _ in range(2000):
        data = rng.randbytes(rng.randrange(0, 65))
        assert crc8_sae_j1850(data) == crc8_bitwise(data)


def test_result_is_a_byte() -> None:
    rng = random.Random(7)
    for _ in range(200):
        assert 0 <= crc8_sae_j1850(rng.randbytes(8)) <= 0xFF


@pytest.mark.parametrize("seed", range(5))
def test_every_single_bit_flip_changes_crc(seed: int) -> None:
    # A nonzero-constant CRC detects all 1-bit errors; check it on 8-byte frames.
    frame = random.Random(seed).randbytes(8)
    reference = crc8_sae_j1850(frame)
    for bit in range(len(frame) * 8):
        flipped = bytearray(frame)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert crc8_sae_j1850(bytes(flipped)) != reference
