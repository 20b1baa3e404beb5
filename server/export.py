"""A study's answers as CSV, for the experimenter's export (``answers.csv`` in the zip)."""

from __future__ import annotations

import csv
import io

from server.visit import VisitRecord

__all__ = ["ANSWER_COLUMNS", "PLATFORM_IDS", "answers_csv"]

PLATFORM_IDS = ("STUDY_ID", "SESSION_ID")
"""A crowd platform's link parameters kept with the visit (besides the participant's id,
``PROLIFIC_PID``)."""

ANSWER_COLUMNS = ("participant", "study", "block", "question", "answer", "consent",
                  "completed_unix", *PLATFORM_IDS)
"""The columns of a study's ``answers.csv``."""


def answers_csv(records: list[VisitRecord]) -> str:
    """Every answer of every visit, one row each (a visit with none still has a row)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=ANSWER_COLUMNS)
    writer.writeheader()
    for r in records:
        base = {"participant": r.participant, "study": r.study, "consent": r.consent,
                "completed_unix": r.completed_unix, **r.platform}
        rows = [{**base, "block": block, "question": q, "answer": a}
                for block, answers in r.answers.items() for q, a in answers.items()]
        for row in rows or [base]:
            writer.writerow(row)
    return out.getvalue()
