"""The codec's struct layouts and named constants, derived from the DBC when it loads.

Nothing about the frame layout is written here: every page of every message becomes one
precompiled :class:`struct.Struct` read off the DBC signals, by these rules (checked, a
DBC that breaks them is refused with a one-line error):

    bytes 0, 1      <X>_CRC (0|8), <X>_Counter (8|4) and the nibble signal (12|4): the E2E header
    8/16/32 bits    one byte-aligned little-endian signal = one field (``B/H/I``, ``b/h/i`` signed)
    24 bits         one field, packed as a 16-bit and an 8-bit part (``HB``) and joined again
    1..7 bits       *flag bits* named ``<WORD>_<Bit>`` (``CMD_Flags_SpHeld``): consecutive
                    bits of one WORD form one unsigned field ``WORD`` (the nodes pack the word as
                    one integer), as wide as the room up to the next signal or the frame end
    gaps            whole reserved bytes (``x``: sent as 0, ignored on receive)

The Python names of flag bits and enumeration values (``CMD_FLAG_SP_HELD``, ``STATE_RUN``)
are read from the DBC's 1-bit signals and value tables (``VAL_``) through the tables
:data:`BIT_CONSTANTS` and :data:`ENUM_CONSTANTS`, which hold names only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Field", "PageLayout", "BIT_CONSTANTS", "ENUM_CONSTANTS", "page_layouts", "constants",
           "raw_limits", "HEADER_BITS", "split_wide", "join_wide"]

#: Python constant -> DBC 1-bit signal; the constant is the signal's mask in its flag word
BIT_CONSTANTS = {
    "CMD_FLAG_SP_HELD": "CMD_Flags_SpHeld", "CMD_FLAG_SAT_W1": "CMD_Flags_SatW1",
    "CMD_FLAG_SAT_W2": "CMD_Flags_SatW2", "CMD_FLAG_WATCHDOG": "CMD_Flags_Watchdog",
    "FAULT_ILIM1": "PS_Faults_ILim1", "FAULT_ILIM2": "PS_Faults_ILim2",
    "FAULT_ULIM1": "PS_Faults_ULim1", "FAULT_ULIM2": "PS_Faults_ULim2",
    "FAULT_CLIPPED": "PS_Faults_Clipped", "FAULT_CMD_HELD": "PS_Faults_CmdHeld",
    "FAULT_AMP_OFF": "PS_Faults_AmpOff",
}
#: constant prefix -> (DBC signal whose value table names the values, signals that must share it)
ENUM_CONSTANTS = {
    "STATE_": ("HH_State", ("BH_State", "PH_State", "PD_State", "BS_State", "HS_State")),
    "CLOCK_": ("PD_ClockMode", ()),
}
HEADER_BITS = 16          # bytes 0 and 1: CRC, alive counter, nibble

_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
          (32, False): "I", (32, True): "i"}


@dataclass(frozen=True)
class Field:
    """One value of a page's values tuple.

    ``name``: the DBC signal, or for flag bits their WORD; ``bits``: (signal, shift, length)
    of each flag bit in the word (empty for a plain signal); ``wide``: a 24-bit field.
    """
    name: str
    code: str
    signed: bool = False
    wide: bool = False
    bits: tuple = ()


@dataclass(frozen=True)
class PageLayout:
    """A page (or the only layout of a message): its struct format over bytes 0..DLC-1 and fields."""
    fmt: str
    fields: tuple

    @property
    def names(self) -> tuple:
        return tuple(f.name for f in self.fields)

    @property
    def wide(self) -> tuple:
        """Indices of the 24-bit fields (empty for almost every page)."""
        return tuple(i for i, f in enumerate(self.fields) if f.wide)


def _word(sig) -> str | None:
    head, sep, _ = sig.name.rpartition("_")
    return head if sep and "_" in head else None


def _flag_word(m, sigs: list, i: int) -> tuple[Field, int, int]:
    """The flag word starting at ``sigs[i]``: (field, index after it, end bit)."""
    first = sigs[i]
    word = _word(first)
    if word is None:
        raise ValueError(f"DBC {m.name}: {first.length}-bit signal {first.name} is not a flag bit "
                         f"named <WORD>_<Bit>")
    j = i
    while j < len(sigs) and sigs[j].length < 8 and _word(sigs[j]) == word:
        j += 1
    if j < len(sigs) and sigs[j].start % 8:
        raise ValueError(f"DBC {m.name}: {sigs[j].length}-bit signal {sigs[j].name} follows flag word {word} "
                         f"but is not a flag bit named {word}_<Bit>")
    room = (sigs[j].start if j < len(sigs) else 8 * m.length) - first.start
    extent = sigs[j - 1].start + sigs[j - 1].length - first.start
    # the word fills the room up to the next signal if it can, else the smallest word that holds the bits
    fits = [w for w in (8, 16, 32) if extent <= w <= room]
    if not fits:
        raise ValueError(f"DBC {m.name}: flag word {word} needs {extent} bits, {room} are free "
                         f"(an 8, 16 or 32-bit word)")
    width = room if room in fits else fits[0]
    end = first.start + width
    bits = []
    for s in sigs[i:j]:
        if s.is_signed or s.start + s.length > end:
            raise ValueError(f"DBC {m.name}: flag bit {s.name} must be unsigned and inside {word}")
        bits.append((s.name, s.start - first.start, s.length))
    return Field(word, _CODES[width, False], bits=tuple(bits)), j, end


def _layout(m, sigs: list) -> PageLayout:
    fmt, fields, pos, i = "<BB", [], HEADER_BITS, 0
    while i < len(sigs):
        s = sigs[i]
        if s.byte_order != "little_endian" or s.start % 8 or s.start < pos:
            raise ValueError(f"DBC {m.name}: signal {s.name} must be little endian, byte aligned and "
                             f"not overlap (start bit {s.start})")
        fmt += "x" * ((s.start - pos) // 8)
        if s.length < 8:
            f, i, pos = _flag_word(m, sigs, i)
        elif s.length == 24:
            f, i, pos = Field(s.name, "HB", signed=s.is_signed, wide=True), i + 1, s.start + 24
        elif (s.length, s.is_signed) in _CODES:
            f, i, pos = Field(s.name, _CODES[s.length, s.is_signed], s.is_signed), i + 1, s.start + s.length
        else:
            raise ValueError(f"DBC {m.name}: the codec has no {s.length}-bit field ({s.name})")
        fields.append(f)
        fmt += f.code
    if pos > 8 * m.length:
        raise ValueError(f"DBC {m.name}: the signals need {pos} bits, DLC {m.length}")
    fmt += "x" * ((8 * m.length - pos) // 8)
    return PageLayout(fmt, tuple(fields))


def _check_header(m) -> str:
    """Validate bytes 0 and 1 of a message; return the name of its nibble signal (byte 1 bits 4..7)."""
    at = {s.start: s for s in m.signals if s.start < HEADER_BITS}
    want = ((0, 8, "_CRC"), (8, 4, "_Counter"), (12, 4, ""))
    for start, length, suffix in want:
        s = at.get(start)
        if s is None or s.length != length or not s.name.endswith(suffix) or s.is_signed:
            raise ValueError(f"DBC {m.name}: byte 0/1 must hold <X>_CRC 0|8, <X>_Counter 8|4 and a "
                             f"4-bit nibble signal at 12 (found {s.name if s else 'nothing'} at {start})")
    if len(at) != 3:
        raise ValueError(f"DBC {m.name}: only the E2E header may use bytes 0 and 1")
    return at[12].name


def page_layouts(m) -> tuple[str, dict]:
    """(nibble signal name, {page or None: PageLayout}) of one cantools message."""
    nibble = _check_header(m)
    payload = sorted((s for s in m.signals if s.start >= HEADER_BITS), key=lambda s: s.start)
    if not m.is_multiplexed():
        return nibble, {None: _layout(m, payload)}
    mux = m.get_signal_by_name(nibble)
    if not mux.is_multiplexer:
        raise ValueError(f"DBC {m.name}: a multiplexed message needs its nibble {nibble} as multiplexer")
    pages = sorted({p for s in payload for p in (s.multiplexer_ids or ())})
    out = {}
    for p in pages:
        if not 0 <= p <= 15:
            raise ValueError(f"DBC {m.name}: multiplexer page {p} does not fit the 4-bit nibble")
        out[p] = _layout(m, [s for s in payload if s.multiplexer_ids is None or p in s.multiplexer_ids])
    return nibble, out


def raw_limits(sig) -> tuple[int, int]:
    """Raw integer range of a signal: its field width, narrowed by the DBC's [min|max] physical range."""
    n = sig.length
    lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)
    if sig.minimum is not None:
        lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-6))
    if sig.maximum is not None:
        hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-6))
    return lo, hi


def _enum(db, signal: str) -> dict:
    for m in db.messages:
        for s in m.signals:
            if s.name == signal:
                return {str(name): int(v) for v, name in (s.choices or {}).items()}
    raise ValueError(f"DBC: no signal {signal}")


def constants(db) -> dict:
    """The named constants (flag masks, enumeration values) read from the DBC, by Python name."""
    masks = {}
    for m in db.messages:
        _, pages = page_layouts(m)
        for lay in pages.values():
            for f in lay.fields:
                masks.update({b[0]: ((1 << b[2]) - 1) << b[1] for b in f.bits})
    out = {}
    for const, sig in BIT_CONSTANTS.items():
        if sig not in masks:
            raise ValueError(f"DBC: flag bit {sig} ({const}) is missing")
        out[const] = masks[sig]
    for prefix, (sig, same) in ENUM_CONSTANTS.items():
        table = _enum(db, sig)
        if not table:
            raise ValueError(f"DBC: signal {sig} has no value table (VAL_)")
        for other in same:
            if _enum(db, other) != table:
                raise ValueError(f"DBC: value table of {other} differs from {sig}'s")
        out.update({prefix + name: v for name, v in table.items()})
    return out


def split_wide(values: tuple, lay) -> tuple:
    """24-bit fields as (low 16, high 8) pairs for the struct (two's complement if signed)."""
    out = []
    for v, f in zip(values, lay.fields):
        if f.wide:
            u = v & 0xFFFFFF
            out += (u & 0xFFFF, u >> 16)
        else:
            out.append(v)
    return tuple(out)


def join_wide(vals: tuple, lay) -> tuple:
    """The inverse of :func:`split_wide`: the struct's (low 16, high 8) pairs as 24-bit values."""
    res, i = [], 0
    for f in lay.fields:
        if f.wide:
            u = vals[i] | (vals[i + 1] << 16)
            res.append(u - 0x1000000 if f.signed and u & 0x800000 else u)
            i += 2
        else:
            res.append(vals[i])
            i += 1
    return tuple(res)
