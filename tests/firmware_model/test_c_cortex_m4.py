"""The C board cross-built for the Cortex-M4: integer-only from the object, golden vectors bit for bit on
the Thumb-2 code (unicorn), instruction counts, size and stack within the budget docs/porting.md states."""
from __future__ import annotations

import re

import numpy as np
import pytest

from firmware_model import c_build

pytestmark = pytest.mark.needs("arm-gcc")

m4 = pytest.importorskip("firmware_model.c_cortex_m4")
pytest.importorskip("unicorn")

from hil.equiv import vectors as vx  # noqa: E402
from hil.params import Params  # noqa: E402

#: the issue's goal (300) and ceiling (1000) of instructions per step, worst case
GOAL, CEILING = 300, 1000
#: crossfade (issue 15) misses the 300 goal: two lags, the peak envelope and a division (measured 375 worst case);
#: its own budget, well below the ceiling
CROSSFADE_BUDGET = 400


@pytest.fixture(scope="module")
def build():
    return m4.build()


@pytest.fixture(scope="module")
def emu(build):
    return m4.Emulator(build)


@pytest.fixture(scope="module")
def golden():
    return vx.golden_vectors(Params(), "quick")


@pytest.fixture(scope="module")
def thumb(emu):
    """emu.run_case, memoised on (coefficients, inputs): each case runs once on the Thumb code."""
    memo = {}

    def run_case(k, c, l):
        key = (k, np.asarray(c, dtype=np.int64).tobytes(), np.asarray(l, dtype=np.int64).tobytes())
        if key not in memo:
            memo[key] = emu.run_case(k, c, l)
        return memo[key]
    return run_case


def test_object_is_integer_only_and_links_against_nothing(build):
    assert m4.integer_only(build.board_o) == []
    assert m4.integer_only(build.elf) == []
    assert m4.undefined_symbols(build.board_o) == []
    names = {m for _a, m, _o in m4.disassembly(build.board_o)}
    assert "smull" in names                                      # the disassembly was read (64-bit products)


def test_the_integer_only_check_bites(tmp_path):
    """A float and a 64-bit division in the same flags do show up as violations."""
    src = tmp_path / "bad.c"
    src.write_text("#include <stdint.h>\nint64_t q(int64_t a, int64_t b) { return a / b; }\n"
                   "float f(float a, float b) { return a * b; }\n")
    r = c_build.cross_compile([src], include_dirs=(), name="bad")
    bad = m4.integer_only(r["objects"][0])
    assert any("__aeabi_ldivmod" in b for b in bad) and any("__aeabi_fmul" in b for b in bad), bad
    r = c_build.cross_compile([src], ["-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"], include_dirs=(), name="badfpu")
    assert any(b.startswith("VFP instruction") for b in m4.integer_only(r["objects"][0]))


def test_size_and_stack(build):
    s = m4.sizes(build.board_o)
    assert s[".rodata"] == s[".data"] == s[".bss"] == 0          # coefficients live in the caller's const block
    assert 0 < s[".text"] < 4096
    st = m4.stack_usage(build)
    assert 0 < st["worst"]["board_step"] <= 64 and st["worst"]["board_init"] <= 64


def test_golden_vectors_bit_exact_on_the_thumb_code(thumb, golden):
    assert vx.replay(golden, thumb) == []


def test_thumb_replay_detects_a_difference(thumb, golden):
    import copy
    bad = copy.deepcopy(golden)
    bad["boards"][1]["cases"][3]["columns"]["w2"][10] += 1
    assert len(vx.replay(bad, thumb)) == 1


def test_instructions_per_step_within_the_goal(thumb, golden):
    for b in golden["boards"]:
        k = vx.coeffs_from(b)
        n = np.concatenate([thumb(k, c["columns"]["phi_c"], c["columns"]["phi_l"])["insns"] for c in b["cases"]])
        assert n.min() > 50                                   # the count did see the step
        limit = CROSSFADE_BUDGET if b["compensator"] == "crossfade" else GOAL
        assert n.max() <= limit, (b["compensator"], int(n.max()), float(np.median(n)))


def test_target_init_refuses_a_stale_coefficient_block(emu, golden):
    k = vx.coeffs_from(golden["boards"][0])
    assert emu.load_coeffs(k) == 0
    assert emu.load_coeffs(k, version=0x42430000) == -1


def test_block_count_is_the_executed_plus_the_it_skipped_instructions(build):
    """The fast block-hook count against a per-instruction hook: they differ exactly by the conditional
    instructions an IT block skipped (they still issue on the core and count)."""
    from unicorn import UC_HOOK_BLOCK, UC_HOOK_CODE
    import bisect
    e = m4.Emulator(build)
    k = vx.coeffs_from(vx.golden_vectors(Params(), "quick", compensators=("cross",))["boards"][0])
    e.load_coeffs(k)
    blocks, addrs = [], []
    e.mu.hook_add(UC_HOOK_BLOCK, lambda mu, a, s, u: blocks.append((a, s)))
    e.mu.hook_add(UC_HOOK_CODE, lambda mu, a, s, u: addrs.append(a))
    dis = {a: m for a, m, _o in m4.disassembly(build.elf)}
    cond = re.compile(r"^[a-z]+?(eq|ne|cs|cc|hs|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le)(\.[wn])?$")
    for c, l in ((1000, 5), (-200000, 9), ((1 << 31) - 1, (1 << 24) + 7), (3, 3)):
        blocks.clear()
        addrs.clear()
        _w1, _w2, n = e.step(c, l)
        inside = [a for bs, sz in blocks for a in e.insn[bisect.bisect_left(e.insn, bs):bisect.bisect_left(e.insn, bs + sz)]]
        assert n == len(inside)
        skipped = [a for a in inside if a not in set(addrs)]
        assert len(addrs) + len(skipped) == n
        assert all(cond.match(dis[a]) for a in skipped), [dis[a] for a in skipped]
