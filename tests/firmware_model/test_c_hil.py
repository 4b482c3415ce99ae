"""The C board behind the hil commands: firmware header, vectors --check --impl c, board node / demo /
simulate with --impl c."""
from __future__ import annotations

import ctypes as C

import numpy as np
import pytest

from firmware_model import c_board as cb
from firmware_model import c_build, impl
from firmware_model.c_header import coeffs_header, coeffs_version
from hil.cli import main
from hil.equiv.equivalence import compile_params
from hil.params import Params

pytestmark = pytest.mark.needs("cc")


def _header_lib(tmp_path, text: str):
    (tmp_path / "board_coeffs.h").write_text(text)
    src = tmp_path / "get.c"
    src.write_text('#include "board_coeffs.h"\nconst board_coeffs_t *get_coeffs(void) { return &board_coeffs; }\n')
    so = c_build.build_shared([src, c_build.SRC_DIR / "board.c"], include_dirs=(tmp_path, c_build.SRC_DIR),
                              name="hdr")
    L = C.CDLL(str(so))
    L.get_coeffs.restype = C.POINTER(cb.CoeffsC)
    L.board_init.argtypes = [C.POINTER(cb.BoardStateC), C.POINTER(cb.CoeffsC)]
    L.board_init.restype = C.c_int32
    return L


@pytest.mark.parametrize("comp", ["none", "bias", "cross"])
def test_firmware_header_compiles_to_the_compiled_block(tmp_path, comp):
    p = Params().replace(controller={"compensator": comp})
    par = tmp_path / "p.toml"
    par.write_text(p.dumps())
    out = tmp_path / "board_coeffs.h"
    assert main(["firmware", "header", "--params", str(par), "--out", str(out)]) == 0
    text = out.read_text()
    assert "ki       requested" in text and "format A:" in text          # the compile report as comments
    L = _header_lib(tmp_path, text)
    got = L.get_coeffs().contents
    k, _ = compile_params(p)
    want = cb.coeffs_struct(k)
    assert bytes(got) == bytes(want)                                    # every field, version stamp included
    assert L.board_init(C.byref(cb.BoardStateC()), L.get_coeffs()) == cb.BOARD_OK


def test_a_stale_header_fails_board_init(tmp_path):
    k, rep = compile_params(Params())
    L = _header_lib(tmp_path, coeffs_header(k, rep, version=coeffs_version() - 1))
    assert L.board_init(C.byref(cb.BoardStateC()), L.get_coeffs()) == cb.BOARD_E_VERSION


def test_header_to_stdout(capsys):
    assert main(["firmware", "header"]) == 0
    assert "static const board_coeffs_t board_coeffs" in capsys.readouterr().out


def test_vectors_check_impl_c(tmp_path, capsys):
    f = tmp_path / "v.csv"
    assert main(["vectors", "--out", str(f)]) == 0
    assert main(["vectors", "--check", str(f), "--impl", "c"]) == 0
    lines = f.read_text().splitlines()
    i = next(j for j, ln in enumerate(lines) if ln.startswith("2,"))         # a cross row: bump its w1
    row = lines[i].split(",")
    row[5] = str(int(row[5]) + 1)
    lines[i] = ",".join(row)
    f.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    assert main(["vectors", "--check", str(f), "--impl", "c"]) == 1
    assert "column w1 first differs" in capsys.readouterr().out


def test_impl_factory():
    assert impl.get("python").board_step.__module__ == "firmware_model.board_q"
    assert isinstance(impl.get("c"), cb.CBoard)
    with pytest.raises(ValueError, match="python"):
        impl.get("rust")


def test_demo_impl_c_is_bit_exact_and_runs_the_c_board(tmp_path, monkeypatch):
    b = cb.default()
    calls = []
    real = b.board_step
    monkeypatch.setattr(b, "board_step", lambda *a: (calls.append(1), real(*a))[1])
    assert main(["demo", "--impl", "c", "--cycles", "1500", "--out", str(tmp_path), "--no-record"]) == 0
    assert len(calls) >= 1500
    assert "0 mismatches in 1500 commands" in (tmp_path / "summary.txt").read_text()


def test_simulate_impl_c_equals_impl_python(tmp_path):
    for i in ("python", "c"):
        assert main(["simulate", "--impl", i, "--periods", "0.3", "--out", str(tmp_path / i)]) == 0
    a, b = np.load(tmp_path / "python" / "trace.npz"), np.load(tmp_path / "c" / "trace.npz")
    assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)
