"""Tests of formats/manus_csv.py: round trip, the hand-written fixture, and one test per rejected fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formats.errors import FormatError
from formats.manus_csv import MANUS_CHANNELS, GloveLog, read_manus_csv, write_manus_csv

FIXTURES = Path(__file__).parent / "fixtures"
HEADER = ",".join(("Frame", "Elapsed_Time_In_Milliseconds", "Time") + MANUS_CHANNELS)


def row(frame: str, ms: str, first: str = "1.5") -> str:
    return ",".join([frame, ms, "10:00:00.000", first] + ["2.0"] * 19)


def fault(tmp_path: Path, text: str) -> str:
    path = tmp_path / "glove.csv"
    path.write_text(text)
    with pytest.raises(FormatError) as error:
        read_manus_csv(path)
    return str(error.value)


def test_channel_names_and_order() -> None:
    assert len(MANUS_CHANNELS) == 20
    assert MANUS_CHANNELS[:5] == (
        "Thumb_CMC_Spread",
        "Thumb_CMC_Flex",
        "Thumb_PIP_Flex",
        "Thumb_DIP_Flex",
        "Index_MCP_Spread",
    )
    assert MANUS_CHANNELS[-1] == "Pinky_DIP_Flex"


def test_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 40
    log = GloveLog(
        frame=np.arange(100, 100 + n, dtype=np.int64),
        t_s=np.cumsum(rng.uniform(0.005, 0.02, n)),
        time_of_day=tuple(f"09:15:{i:02d}.500, local" for i in range(n)),
        channels=MANUS_CHANNELS,
        values_deg=rng.uniform(-30, 90, (n, 20)),
    )
    write_manus_csv(tmp_path / "glove.csv", log)
    assert (tmp_path / "glove.csv").read_bytes().count(b"\r\n") == n + 1
    back = read_manus_csv(tmp_path / "glove.csv")
    assert np.array_equal(back.frame, log.frame) and back.frame.dtype == np.int64
    assert back.values_deg.tobytes() == log.values_deg.tobytes()
    np.testing.assert_allclose(back.t_s, log.t_s, rtol=1e-15, atol=0)  # through milliseconds: within an ulp
    assert back.time_of_day == log.time_of_day and back.channels == MANUS_CHANNELS


def test_reads_hand_written_fixture_in_any_column_order() -> None:
    log = read_manus_csv(FIXTURES / "manus_ergonomics_3frames.csv")
    assert log.frame.tolist() == [1201, 1202, 1203]
    assert log.t_s.tolist() == [0.0, 0.0155, 0.031]
    assert log.time_of_day == ("14:03:22.120", "14:03:22.135", "14:03:22.151")
    assert log.values_deg.shape == (3, 20)
    values = dict(zip(MANUS_CHANNELS, log.values_deg[0]))
    assert (
        values["Thumb_CMC_Spread"] == 20.0
        and values["Index_MCP_Spread"] == -2.5
        and values["Pinky_DIP_Flex"] == 11.0
    )


def test_rejects_empty_file(tmp_path: Path) -> None:
    assert fault(tmp_path, "") == "glove.csv: file is empty, expected a header and at least one row"


def test_rejects_truncated_last_line(tmp_path: Path) -> None:
    text = "\r\n".join([HEADER, row("1", "0"), row("2", "15")[:40]])
    assert (
        fault(tmp_path, text)
        == "glove.csv: line 3: 9 fields (file truncated in its last line), expected 23 fields as in the header"
    )


def test_rejects_missing_channel(tmp_path: Path) -> None:
    text = "\n".join([HEADER.replace(",Ring_PIP_Flex", ""), row("1", "0")[:-4]])
    expected = 'glove.csv: line 1: missing column "Ring_PIP_Flex", expected Frame, Elapsed_Time_In_Milliseconds, Time and the 20 Manus ergonomics channels'
    assert fault(tmp_path, text) == expected


def test_rejects_wrong_header(tmp_path: Path) -> None:
    text = "Format Version,1.23,Take Name,x\n1,2,3,4\n"
    expected = 'glove.csv: line 1: missing column "Frame", expected Frame, Elapsed_Time_In_Milliseconds, Time and the 20 Manus ergonomics channels'
    assert fault(tmp_path, text) == expected


def test_rejects_duplicate_column(tmp_path: Path) -> None:
    text = "\n".join([HEADER + ",Frame", row("1", "0") + ",1"])
    assert (
        fault(tmp_path, text)
        == 'glove.csv: line 1, column 24 "Frame": duplicate column, expected each column once'
    )


def test_rejects_time_going_back(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("1", "0"), row("2", "15.5"), row("3", "15.25")])
    assert (
        fault(tmp_path, text)
        == 'glove.csv: line 4, "Elapsed_Time_In_Milliseconds": 15.25 after 15.5, expected increasing time'
    )


def test_rejects_duplicated_time(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("1", "0"), row("2", "0")])
    assert (
        fault(tmp_path, text)
        == 'glove.csv: line 3, "Elapsed_Time_In_Milliseconds": 0.0 after 0.0, expected increasing time'
    )


@pytest.mark.parametrize("cell", ["nan", "inf"])
def test_rejects_non_finite(tmp_path: Path, cell: str) -> None:
    text = "\n".join([HEADER, row("1", "0"), row("2", "15", first=cell)])
    assert fault(tmp_path, text) == f'glove.csv: line 3, "Thumb_CMC_Spread": {cell}, expected a finite number'


def test_rejects_fractional_frame(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("1", "0"), row("2.5", "15")])
    assert fault(tmp_path, text) == 'glove.csv: line 3, "Frame": "2.5" is not an integer, expected an integer'


def test_writer_rejects_wrong_shape(tmp_path: Path) -> None:
    log = GloveLog(np.arange(2), np.array([0.0, 0.1]), ("a", "b"), MANUS_CHANNELS, np.zeros((2, 19)))
    with pytest.raises(FormatError) as error:
        write_manus_csv(tmp_path / "out.csv", log)
    assert str(error.value) == "out.csv: values_deg: shape (2, 19), expected (2, 20)"
