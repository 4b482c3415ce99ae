"""Golden vectors of the integer board: input sequences and the expected outputs, for a C/MCU port to replay.

File formats (docs/fixed-point.md, "Golden vectors"), chosen by the file name:

* ``.json``: ``{"format": FORMAT, "boards": [{"compensator", "coeffs": {...}, "cases":
  [{"name", "columns": {col: [ints]}}]}]}``; every number is an integer (q63 states
  may exceed 2^53: parse them as int64, not as double).
* ``.csv``: ``#`` comment lines ``# board=<i> compensator=<name> <coeff>=<int> ...``, then one
  header line and one row per step: ``board,case,k,<COLUMNS>``.

Each case starts from :func:`board_init` (all zero).  Columns per step k:
inputs ``phi_c, phi_l`` (int32), outputs ``w1, w2`` (int16), and the signals and
states after the step ``theta`` (counts), ``v, th1, th2`` (A), ``x_acc, acc1, acc2`` (q63),
``sat`` (sum of all saturation counters so far).
"""
from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from firmware_model.board_q import BoardCoeffs, board_init, board_step

from hil.equiv.boards import compile_params
from hil.equiv.stimuli import open_loop_stimuli
from hil.params import Params

__all__ = ["FORMAT", "INPUTS", "COLUMNS", "COEFF_FIELDS", "run_case", "golden_vectors", "write", "read", "coeffs_from",
           "replay"]

FORMAT = "backlash-hil golden vectors v1"
INPUTS = ("phi_c", "phi_l")
COLUMNS = ("phi_c", "phi_l", "w1", "w2", "theta", "v", "th1", "th2", "x_acc", "acc1", "acc2", "sat")
COEFF_FIELDS = tuple(f.name for f in dataclasses.fields(BoardCoeffs) if f.init)


def _cases(params: Params, level: str) -> list[tuple[str, list[int], list[int]]]:
    bits = params.interface.load_encoder_bits
    M, H = 1 << bits, 1 << (bits - 1)
    cases = [(s.name, [int(v) for v in s.c], [int(v) for v in s.l]) for s in open_loop_stimuli(params, level)]
    # what only the integer model defines: the exact half-turn tie, inputs beyond their range
    tie_c = [H, -H, H + 5 * M, 0] * 25
    tie_l = [0, 0, 0, H] * 25
    cases.append(("half-turn tie", tie_c, tie_l))
    bad_l = [-1, M, -(1 << 31), (1 << 31) - 1, M - 1, 0, M + 12345, -999] * 25
    cases.append(("load encoder out of range", [1000 * (k % 7 - 3) for k in range(len(bad_l))], bad_l))
    return cases


def run_case(coeffs: BoardCoeffs, c: list[int], l: list[int]) -> dict:
    """Run the integer board from init over one input sequence; every column of :data:`COLUMNS`."""
    st = board_init(coeffs)
    cols = {k: [] for k in COLUMNS}
    for ci, li in zip(c, l):
        w1, w2 = board_step(st, coeffs, ci, li)
        for k, v in (("phi_c", ci), ("phi_l", li), ("w1", w1), ("w2", w2), ("theta", st.theta), ("v", st.v),
                     ("th1", st.th1), ("th2", st.th2), ("x_acc", st.x_acc), ("acc1", st.lag1.acc),
                     ("acc2", st.lag2.acc), ("sat", sum(st.counters().values()))):
            cols[k].append(int(v))
    return cols


def golden_vectors(params: Params, level: str = "quick",
                   compensators=("none", "bias", "cross", "fade", "envfade", "crossfade")) -> dict:
    """Vectors for each compensator of ``params`` (other design values as given)."""
    boards = []
    for comp in compensators:
        p = params.replace(controller={"compensator": comp})
        coeffs, _ = compile_params(p)
        cases = [{"name": name, "columns": run_case(coeffs, c, l)} for name, c, l in _cases(p, level)]
        boards.append({"compensator": comp, "coeffs": {f: getattr(coeffs, f) for f in COEFF_FIELDS},
                       "cases": cases})
    return {"format": FORMAT, "columns": list(COLUMNS), "params": params.to_dict(), "boards": boards}


def write(vec: dict, path: str | Path) -> None:
    path = Path(path)
    if path.suffix == ".json":
        path.write_text(json.dumps(vec) + "\n")
    elif path.suffix == ".csv":
        with path.open("w", newline="") as f:
            f.write(f"# {FORMAT}\n")
            for i, b in enumerate(vec["boards"]):
                f.write(f"# board={i} compensator={b['compensator']} "
                        + " ".join(f"{k}={v}" for k, v in b["coeffs"].items()) + "\n")
            w = csv.writer(f)
            w.writerow(["board", "case", "k", *COLUMNS])
            for i, b in enumerate(vec["boards"]):
                for case in b["cases"]:
                    cols = case["columns"]
                    for k in range(len(cols["phi_c"])):
                        w.writerow([i, case["name"], k, *(cols[c][k] for c in COLUMNS)])
    else:
        raise ValueError(f"vectors file must end in .json or .csv, got {path.name!r}")


def read(path: str | Path) -> dict:
    """Read a vectors file (either format) back into the :func:`golden_vectors` structure."""
    path = Path(path)
    if path.suffix == ".json":
        vec = json.loads(path.read_text())
        if vec.get("format") != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT!r} file")
        return vec
    if path.suffix != ".csv":
        raise ValueError(f"vectors file must end in .json or .csv, got {path.name!r}")
    boards: list[dict] = []
    with path.open(newline="") as f:
        first = f.readline().strip()
        if first != f"# {FORMAT}":
            raise ValueError(f"{path}: not a {FORMAT!r} file")
        lines = [ln for ln in f]
    body = []
    for ln in lines:
        if ln.startswith("# board="):
            kv = dict(item.split("=", 1) for item in ln[2:].split())
            boards.append({"compensator": kv.pop("compensator"),
                           "coeffs": {k: int(kv[k]) for k in COEFF_FIELDS}, "cases": []})
        else:
            body.append(ln)
    rows = csv.reader(body)
    header = next(rows)
    if header != ["board", "case", "k", *COLUMNS]:
        raise ValueError(f"{path}: unexpected header {header}")
    index: dict = {}
    for row in rows:
        bi, name = int(row[0]), row[1]
        key = (bi, name)
        if key not in index:
            case = {"name": name, "columns": {c: [] for c in COLUMNS}}
            boards[bi]["cases"].append(case)
            index[key] = case
        for c, v in zip(COLUMNS, row[3:]):
            index[key]["columns"][c].append(int(v))
    return {"format": FORMAT, "columns": list(COLUMNS), "boards": boards}


def coeffs_from(board: dict) -> BoardCoeffs:
    """The integer coefficient block of one board, exactly as stored (no recompilation)."""
    return BoardCoeffs(**{k: int(board["coeffs"][k]) for k in COEFF_FIELDS})


def replay(vec: dict, runner=None) -> list[str]:
    """Replay every case with ``runner(coeffs, c, l) -> columns`` (default: the scalar model); mismatches."""
    runner = runner or run_case
    bad = []
    for bi, b in enumerate(vec["boards"]):
        k = coeffs_from(b)
        for case in b["cases"]:
            cols = case["columns"]
            got = runner(k, cols["phi_c"], cols["phi_l"])
            for c in COLUMNS:
                if c not in got:
                    continue
                exp = np.asarray(cols[c], dtype=object)
                have = np.asarray(got[c], dtype=object)
                if len(exp) != len(have) or not all(int(a) == int(b_) for a, b_ in zip(exp, have)):
                    j = next((i for i, (a, b_) in enumerate(zip(exp, have)) if int(a) != int(b_)), len(have))
                    bad.append(f"board {bi} ({b['compensator']}) case {case['name']!r} column {c} first differs "
                               f"at k={j}")
    return bad
