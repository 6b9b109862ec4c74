"""The dataset CSV layouts: sizes checked before any row is parsed."""

from __future__ import annotations

import pytest

from roadload_service.datasets import formats
from roadload_service.datasets.formats import SURVEY_COLUMNS, CsvFormatError

HEADER = ",".join(SURVEY_COLUMNS)
ROW = ",".join(["100"] + ["0"] * 14)


def test_survey_rows_up_to_the_limit_are_parsed() -> None:
    text = HEADER + "\n" + "\n".join([ROW] * 50) + "\n\n,,,\n"
    assert len(formats.survey_from_csv(text, max_rows=50)) == 50


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_survey_over_the_row_limit_is_refused_before_parsing(newline: str) -> None:
    text = HEADER + newline + newline.join([ROW] * 51)
    with pytest.raises(CsvFormatError, match=r"^more than 50 survey rows; .* at most 50$"):
        formats.survey_from_csv(text, max_rows=50)


def test_a_line_of_many_empty_cells_is_refused_by_its_width() -> None:
    text = HEADER + "\n\n" + ROW + "\n" + "," * 1_000_000 + "\n"
    with pytest.raises(CsvFormatError, match=r"^row 3: more than 15 columns, expected 15$"):
        formats.survey_from_csv(text, max_rows=10)


def test_tables_csv_row_cap() -> None:
    header = ",".join(formats.TABLE_COLUMNS)
    row = "city" + ",1" * (len(formats.TABLE_COLUMNS) - 1)
    text = header + "\n" + "\n".join([row] * (formats.MAX_TABLE_ROWS + 1))
    with pytest.raises(CsvFormatError, match=r"more than 1000 table rows"):
        formats.tables_from_csv(text)
    # under the cap, the layout's own rules speak
    with pytest.raises(CsvFormatError, match=r"row 3: road type 'city' repeated"):
        formats.tables_from_csv(header + "\n" + row + "\n" + row)


def test_check_extent_counts_non_blank_rows() -> None:
    text = HEADER + "\n\n" + ROW + "\n  \n" + ROW + "\n, ,\n"
    assert formats.check_extent(text, columns=15, max_rows=5, what="survey") == 2
