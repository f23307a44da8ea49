from collections import Counter

import pytest

from canwire.busload import bus_load_percent, frame_bits_worst_case


# Values from can-utils canframelen.h (CFL_WORSTCASE): SFF 55 + 10n, EFF 80 + 10n.
@pytest.mark.parametrize(
    "dlc, extended, bits",
    [
        (0, False, 55),
        (1, False, 65),
        (8, False, 135),
        (0, True, 80),
        (4, True, 120),
        (8, True, 160),
    ],
)
def test_frame_bits_known_values(dlc: int, extended: bool, bits: int) -> None:
    assert frame_bits_worst_case(dlc, extended) == bits


@pytest.mark.parametrize("dlc", range(9))
def test_matches_canframelen_h_derivation(dlc: int) -> None:
    # The unsimplified expressions of the header, with C integer division.
    assert frame_bits_worst_case(dlc, False) == (34 + 8 * dlc - 1) // 4 + 34 + 8 * dlc + 13
    assert frame_bits_worst_case(dlc, True) == (54 + 8 * dlc - 1) // 4 + 54 + 8 * dlc + 13


@pytest.mark.parametrize("dlc", range(9))
def test_worst_case_exceeds_unstuffed_length(dlc: int) -> None:
    # CFL_NO_BITSTUFFING in canframelen.c is 47 + 8n / 67 + 8n.
    assert frame_bits_worst_case(dlc, False) > 47 + 8 * dlc
    assert frame_bits_worst_case(dlc, True) > 67 + 8 * dlc


@pytest.mark.parametrize("dlc", [-1, 9, 15, 64])
def test_rejects_non_classic_lengths(dlc: int) -> None:
    with pytest.raises(ValueError):
        frame_bits_worst_case(dlc, False)


def test_load_example_1khz_control_loop() -> None:
    # Two drives: one 8-byte SFF command each + one 8-byte SFF feedback each,
    # at 1 kHz for 1 s on 1 Mbit/s: 4000 frames * 135 bits = 540000 bits -> 54 %.
    counts = {(8, False): 4000}
    assert bus_load_percent(counts, 1.0, 1_000_000) == pytest.approx(54.0)


def test_load_mixed_frames_and_window() -> None:
    # 100 ms at 500 kbit/s: 200 * 135 + 50 * 80 + 10 * 160 = 32600 bits
    # out of 50000 available -> 65.2 %.
    counts = Counter({(8, False): 200, (0, True): 50, (8, True): 10})
    assert bus_load_percent(counts, 0.1, 500_000) == pytest.approx(65.2)


def test_load_can_exceed_100_percent() -> None:
    assert bus_load_percent({(8, False): 10_000}, 1.0, 1_000_000) == pytest.approx(135.0)


def test_empty_window_is_zero_load() -> None:
    assert bus_load_percent({}, 1.0, 500_000) == 0.0


@pytest.mark.parametrize(
    "counts, duration_s, bitrate",
    [
        ({(8, False): 1}, 0.0, 500_000),
        ({(8, False): 1}, -1.0, 500_000),
        ({(8, False): 1}, 1.0, 0),
        ({(8, False): -1}, 1.0, 500_000),
        ({(9, False): 1}, 1.0, 500_000),
    ],
)
def test_rejects_bad_arguments(counts, duration_s: float, bitrate: int) -> None:
    with pytest.raises(ValueError):
        bus_load_percent(counts, duration_s, bitrate)
