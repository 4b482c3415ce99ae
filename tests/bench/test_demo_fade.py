"""``backlash-hil demo`` with the new compensators (issue 15): the board node compiles fade / envfade from
compile_board and its commands equal the integer model bit for bit (Python model and C port)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.parametrize("comp, impl", [("fade", "python"), pytest.param("envfade", "python", marks=pytest.mark.slow),
                                        pytest.param("crossfade", "python", marks=pytest.mark.slow),
                                        pytest.param("crossfade", "c", marks=pytest.mark.needs("cc")),
                                        pytest.param("envfade", "c", marks=[pytest.mark.needs("cc"), pytest.mark.slow])])
def test_demo_passes_bit_exact_with_the_new_compensators(tmp_path, comp, impl):
    pf = tmp_path / "p.toml"
    pf.write_text(f'[controller]\ncompensator = "{comp}"\ndelta_deg = 0.005\nv_f_deg = 0.025\nT_f = 0.25\nT1 = 0.15\n'
                  'r_f = 0.55\nT_E = 20.0\n')
    p = subprocess.run([sys.executable, "-m", "hil.cli", "demo", "--params", str(pf), "--cycles", "3000",
                        "--no-record", "--impl", impl, "--out", "d"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    rep = json.loads((tmp_path / "d" / "report.json").read_text())
    assert rep["pass"] is True and rep["params"]["controller"]["compensator"] == comp
    assert "board == integer model (bit-exact): 0 mismatches in 3000 commands" in p.stdout
