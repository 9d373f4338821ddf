"""Subjects' consent records (schema ``consent``): what each allows a release to hold."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

from gsdata import schema
from gsdata.errors import SchemaError
from gsdata.layout import Layout


@dataclass(frozen=True)
class Consent:
    """One subject's consent as recorded."""

    subject: str
    status: str
    parts: tuple[str, ...]
    licence: str
    until: dt.date | None


@dataclass(frozen=True)
class Decision:
    """What a release may hold of one subject: the parts allowed (empty: none) and, for what is left
    out, why."""

    subject: str
    parts: tuple[str, ...]
    licence: str | None
    excluded: tuple[str, ...]
    reason: str


def read_consent(layout: Layout, subject: str) -> Consent | None:
    """The subject's consent.json, validated; None when there is none."""
    path = layout.consent_file(subject)
    if not path.exists():
        return None
    doc = schema.read(path, "consent")
    if doc["subject"] != subject:
        raise SchemaError(str(path), [("subject", f"record of {doc['subject']!r} in the folder of {subject!r}")])
    until = dt.date.fromisoformat(doc["until"]) if doc.get("until") else None
    return Consent(subject, doc["status"], tuple(doc["parts"]), doc["licence"], until)


def decide(layout: Layout, subject: str, wanted: tuple[str, ...], today: dt.date) -> Decision:
    """Which of the wanted parts the subject's consent allows on `today`."""
    try:
        consent = read_consent(layout, subject)
    except SchemaError as exc:
        return Decision(subject, (), None, wanted, f"unreadable consent record: {exc}")
    if consent is None:
        where = layout.relative(layout.consent_file(subject))
        return Decision(subject, (), None, wanted, f"no consent record ({where})")
    if consent.status == "withdrawn":
        return Decision(subject, (), consent.licence, wanted, "consent withdrawn")
    if consent.until is not None and consent.until < today:
        return Decision(subject, (), consent.licence, wanted, f"consent expired on {consent.until.isoformat()}")
    allowed = wanted if "all" in consent.parts else tuple(p for p in wanted if p in consent.parts)
    left = tuple(p for p in wanted if p not in allowed)
    return Decision(subject, allowed, consent.licence, left, "not in the parts consented to" if left else "")
