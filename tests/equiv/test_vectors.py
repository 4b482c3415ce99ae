"""Golden vectors: both file formats round-trip, replay is bit-exact, tampering is caught, contents checked by hand."""
from __future__ import annotations

import math

import pytest

from hil.equiv import vectors as vx
from hil.cli import main
from hil.params import SPEED_WORD_MAX, Params


@pytest.fixture(scope="module")
def vec():
    return vx.golden_vectors(Params(), "quick")


@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_round_trip_and_replay(vec, tmp_path, suffix):
    path = tmp_path / f"v{suffix}"
    vx.write(vec, path)
    back = vx.read(path)
    assert [b["coeffs"] for b in back["boards"]] == [b["coeffs"] for b in vec["boards"]]
    assert vx.replay(back) == []
    # one changed expected word is found and located
    case = back["boards"][2]["cases"][3]
    case["columns"]["w2"][17] += 1
    bad = vx.replay(back)
    assert len(bad) == 1 and "column w2" in bad[0] and "k=17" in bad[0]


def test_contents_by_hand(vec):
    H = 1 << (Params().interface.load_encoder_bits - 1)
    none = vec["boards"][0]
    assert none["compensator"] == "none"
    for case in none["cases"]:
        col = case["columns"]
        # first step: x = 0, so v = theta and w = clip(round half up(0.1875 theta))
        th = col["theta"][0]
        assert col["w1"][0] == max(-SPEED_WORD_MAX, min(SPEED_WORD_MAX, math.floor(0.1875 * th + 0.5)))
        for c in ("w1", "w2"):
            assert all(-SPEED_WORD_MAX <= w <= SPEED_WORD_MAX for w in col[c])
    tie = next(c for c in none["cases"] if c["name"] == "half-turn tie")["columns"]
    assert tie["theta"][:4] == [-H, -H, -H, -H]        # exactly half a turn maps to -2^(b-1)
    bad = next(c for c in none["cases"] if c["name"] == "load encoder out of range")["columns"]
    assert bad["sat"][0] == 1 and bad["sat"][1] == 2    # -1 and 2^b both counted
    assert bad["theta"][0] == -3000 and bad["theta"][4] == 1000 + 1     # l = -1 -> 0; l = 2^b-1 is one count below 0


def test_cli_writes_and_checks(tmp_path, capsys):
    out = tmp_path / "g.csv"
    assert main(["vectors", "--out", str(out)]) == 0
    assert main(["vectors", "--check", str(out)]) == 0
    text = out.read_text().splitlines()
    text[20] = text[20].rsplit(",", 1)[0] + ",999"          # corrupt one 'sat' entry
    out.write_text("\n".join(text) + "\n")
    assert main(["vectors", "--check", str(out)]) == 1
    assert main(["vectors", "--out", str(tmp_path / "g.txt")]) == 2      # clear error, not a crash
    assert "must end in .json or .csv" in capsys.readouterr().err
