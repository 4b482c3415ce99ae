"""Loading the bench DBC (``hil/wire/backlash.dbc``) with cantools, and its E2E DataID lists."""
from __future__ import annotations

import functools
from pathlib import Path

__all__ = ["DBC_PATH", "TAG_MOD", "load_database", "data_ids"]

DBC_PATH = Path(__file__).with_name("backlash.dbc")
TAG_MOD = 16          # cycle tags and alive counters run modulo 16 (4-bit fields)


@functools.lru_cache(maxsize=4)
def load_database(path: str | None = None):
    """Load the bench DBC with cantools (cached).  ``path`` defaults to the packaged file.

    Each message also gets cantools' AUTOSAR E2E properties (profile 2, its DataID list),
    so ``cantools.autosar.check_profile2_crc(data, db.get_message_by_name(...))`` works.
    """
    import cantools   # imported lazily: nodes that only use the codec do not pay for it
    p = Path(path) if path else DBC_PATH
    if not p.is_file():
        raise FileNotFoundError(f"DBC file not found: {p}")
    db = cantools.database.load_file(str(p), database_format="dbc", strict=True)
    _attach_e2e(db)
    return db


def data_ids(m) -> tuple[int, ...]:
    attr = m.dbc.attributes.get("E2E_DataIDList") if m.dbc else None
    if attr is None:
        raise ValueError(f"DBC message {m.name} lacks the E2E_DataIDList attribute")
    try:
        ids = tuple(int(x, 0) for x in str(attr.value).split(","))
    except ValueError:
        ids = ()
    if len(ids) != TAG_MOD or not all(0 <= i <= 255 for i in ids):
        raise ValueError(f"DBC message {m.name}: E2E_DataIDList needs 16 byte values")
    return ids


def _attach_e2e(db) -> None:
    """cantools' AUTOSAR E2E properties on every message that has an ``E2E_DataIDList``."""
    from cantools.database.can.formats.arxml.end_to_end_properties import AutosarEnd2EndProperties
    from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
    for m in db.messages:
        if m.dbc is None or "E2E_DataIDList" not in m.dbc.attributes or m.autosar is not None:
            continue
        e2e = AutosarEnd2EndProperties()
        e2e.category = "Profile2"
        e2e.data_ids = list(data_ids(m))
        e2e.payload_length = m.length
        spec = AutosarMessageSpecifics()
        spec._e2e = e2e
        m.autosar = spec
