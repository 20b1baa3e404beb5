"""The experimenter's CSV tables (``answers.csv``, ``recordings.csv``), safe to open in a
spreadsheet.

A spreadsheet reads a cell that starts with ``=``, ``+``, ``-``, ``@``, a tab or a carriage
return as a formula (``=HYPERLINK(...)``, ``+cmd|...``, ``@SUM(...)``, ``-2+3``), and any text
a participant types or a link carries (an answer, ``STUDY_ID``, a participant id such as
``-2-3``) could be one. Every text cell that starts so is written with a ``'`` before it
(OWASP's rule for CSV injection), so it reads as the text it is; numbers are written as they
are (a number's digits are no formula). The CSV is for reading; the raw values stay, unchanged,
in the JSON beside it: each visit's ``visits/PARTICIPANT.json`` in the study's export (and
``RECORDINGS/PARTICIPANT/visit-STUDY.json``), and each recording's header and end line.

Participant ids that start with ``-`` (the only formula character their pattern,
``[A-Za-z0-9_-]``, allows) are accepted, not refused: the rule here makes every cell safe
whatever put it there (an answer, a link's parameter, a file name), so refusing them would add
no safety to the tables, and would turn away a participant whose platform's ids look so; the
id stays as given in the folder names and the JSON, and reads ``'-2-3`` in the CSV only.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping
from typing import Any, Literal

__all__ = ["ANSWER_COLUMNS", "FORMULA_STARTS", "PLATFORM_IDS", "csv_table", "neutral"]

PLATFORM_IDS = ("STUDY_ID", "SESSION_ID")
"""A crowd platform's link parameters kept with the visit (besides the participant's id,
``PROLIFIC_PID``)."""

ANSWER_COLUMNS = ("participant", "study", "block", "question", "answer", "consent",
                  "completed_unix", *PLATFORM_IDS)
"""The columns of a study's ``answers.csv``."""

FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
"""First characters that make a spreadsheet read a cell as a formula."""


def neutral(value: Any) -> Any:
    """``value`` as a CSV cell a spreadsheet shows as text: a string that starts with one of
    ``FORMULA_STARTS`` gets a ``'`` before it; anything else is returned as it is."""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def csv_table(columns: Iterable[str], rows: Iterable[Mapping[str, Any]],
              extra: Literal["raise", "ignore"] = "raise") -> str:
    """CSV text: a header of ``columns``, then one line per row, every cell ``neutral``.
    extra: what to do with a row's keys that are not columns (``csv.DictWriter``'s
    ``extrasaction``)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(columns), extrasaction=extra)
    writer.writeheader()
    for row in rows:
        writer.writerow({key: neutral(value) for key, value in row.items()})
    return out.getvalue()
