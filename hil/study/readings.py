"""Other readings of the paper's Fig. 5 (the cross-connection BCD), as float-reference variants.

The paper describes Fig. 5 in words only (Sec. 4); docs/fig5-readings.md quotes each sentence
and shows how every reading below satisfies it.  All readings share the splitter, the sign
switches s+ = [v > 0] in {0, 1} and s- = -[v < 0] in {-1, 0}, the modulus |s-| and the lag
Lag_T = 1/(T s + 1) discretised as everywhere (y[k] = (1 - a) y[k-1] + a x[k], a = 1 - exp(-Ts/T)).
With p = s+ v = max(v, 0) and n = |s-| v = min(v, 0):

===================  ==========================================================================
reading              BCD outputs (theta1, theta2)
===================  ==========================================================================
``gated-lag``        p + Lag_T1(n),           n + Lag_T2(p)             the default (reference.py)
``gate-lag``         p + Lag_T1(|s-|) v,      n + Lag_T2(s+) v          the lag smooths the gate
``gate-lag-abs``     p + Lag_T1(s-) |v|,      n + Lag_T2(s+) |v|        modulus on the signal
``one-channel-lag``  p + n = v,               Lag_T2(p) + Lag_T1(n)     only channel 2 delayed
===================  ==========================================================================

Every reading gives theta1 = theta2 = v at T1 = T2 = 0 and in steady one-direction motion.
They differ at a reversal of v: which channel keeps its old sign, for how long and how hard.
Only the ``cross`` compensator changes; none, bias, ideal and the others run the reference.

A reading runs in the compiled batch as its own kernel (:func:`kernel`), so the whole paper
study runs per reading: ``run_study(params, out, kernel=readings.kernel("gate-lag"))``.
"""
from __future__ import annotations

from numba import njit

from firmware_model import reference
from firmware_model.design import COMP_CROSS, COMP_NONE
from hil.sim import loop
from virtual_plant import encoders

__all__ = ["READINGS", "DEFAULT", "READING_CODES", "bcd_reading", "kernel", "TOGETHER", "score", "run_all", "table",
           "collect"]

#: reading name -> one-line description (docs/fig5-readings.md has the derivations)
READINGS = {
    "gated-lag": "the gated signals cross over through the lags: p + Lag(n), n + Lag(p) (default)",
    "gate-lag": "the lags act on the switches' gates, the products take v: p + Lag(|s-|) v, n + Lag(s+) v",
    "gate-lag-abs": "the lags act on the gates, the modulus on the signal: p + Lag(s-) |v|, n + Lag(s+) |v|",
    "one-channel-lag": "channel 1 gets v, channel 2 the lagged branches: v, Lag(p) + Lag(n)",
}
DEFAULT = "gated-lag"
#: reading name -> its code, the ``reading`` argument of :func:`bcd_reading` (index in READINGS)
READING_CODES = {name: j for j, name in enumerate(READINGS)}

_step = njit(cache=True)(reference.controller_step)
_counts = njit(cache=True)(encoders.absolute_counts)


@njit(cache=True)
def bcd_reading(reading, v, y1, y2, a1, a2):
    """The cross BCD of reading code ``reading`` (index in READINGS) on the PI output v [rad].

    y1, y2: lag states (previous outputs of Lag_T1, Lag_T2); a1, a2 lag coefficients.
    Returns (theta1, theta2, y1, y2).
    """
    sp = 1.0 if v > 0.0 else 0.0
    sm = -1.0 if v < 0.0 else 0.0
    p = v if v > 0.0 else 0.0                         # = s+ v and |s-| v, in the reference's form
    n = v if v < 0.0 else 0.0
    av = v if v >= 0.0 else -v
    if reading == 1:                                   # gate-lag
        y1 = (1.0 - a1) * y1 + a1 * (-sm)
        y2 = (1.0 - a2) * y2 + a2 * sp
        return p + y1 * v, n + y2 * v, y1, y2
    if reading == 2:                                   # gate-lag-abs
        y1 = (1.0 - a1) * y1 + a1 * sm
        y2 = (1.0 - a2) * y2 + a2 * sp
        return p + y1 * av, n + y2 * av, y1, y2
    if reading == 3:                                   # one-channel-lag
        y1 = (1.0 - a1) * y1 + a1 * n
        y2 = (1.0 - a2) * y2 + a2 * p
        return v, y2 + y1, y1, y2
    y1 = (1.0 - a1) * y1 + a1 * n                      # gated-lag (the reference's cross)
    y2 = (1.0 - a2) * y2 + a2 * p
    return p + y1, n + y2, y1, y2


@njit(cache=True)
def _clip(w, w_max):
    if w > w_max:
        return w_max
    if w < -w_max:
        return -w_max
    return w


def _make_board(code: int):
    """A batch-kernel board step (signature of hil.sim.loop.batch_board) running reading ``code``."""
    @njit
    def board(phi_c, thl, bits, lsb, S, b, C):
        cl = _counts(thl, bits)
        mode = int(C[b, 0])
        if mode != COMP_CROSS:
            w1, w2, S[0, b], S[1, b], S[2, b], th, v = _step(
                phi_c, cl * lsb, S[0, b], S[1, b], S[2, b], mode, C[b, 1], C[b, 2], C[b, 3],
                C[b, 4], C[b, 5], C[b, 6], C[b, 7], C[b, 8], C[b, 9], C[b, 10])
            return w1, w2
        # the PI (and its state update) of the reference, run as "none" to obtain v
        w1, w2, x, y1, y2, th, v = _step(
            phi_c, cl * lsb, S[0, b], 0.0, 0.0, COMP_NONE, C[b, 1], C[b, 2], C[b, 3],
            C[b, 4], C[b, 5], C[b, 6], C[b, 7], C[b, 8], C[b, 9], C[b, 10])
        th1, th2, S[1, b], S[2, b] = bcd_reading(code, v, S[1, b], S[2, b], C[b, 4], C[b, 5])
        S[0, b] = x
        return _clip(C[b, 6] * th1, C[b, 7]), _clip(C[b, 6] * th2, C[b, 7])
    return board


def kernel(name: str) -> str:
    """Register (once) and return the batch-kernel name that runs reading ``name``."""
    if name not in READINGS:
        raise ValueError(f"unknown reading {name!r}; known: {', '.join(READINGS)}")
    key = f"reading-{name}"
    if key not in loop.KERNELS:
        loop.register_board(key, _make_board(READING_CODES[name]))
    return key


#: what "reproduces Figs. 7-10 together" means: summary.claims rows that must all be "reproduced"
TOGETHER = ("Cross, small T: the dynamics of the main movement is close to the ideal model",
            "Cross, T = 0.2 s: no thrust torques",
            "Transition point T* = 0.65 s",
            "Cross, T = 1.0 s: efficiency 30-40 %")


def score(results: dict) -> dict:
    """Every claim's verdict for one study's results, and whether the TOGETHER set holds."""
    from hil.study.summary import claims
    rows = claims(results)
    verdicts = {r["claim"]: r["verdict"] for r in rows}
    return {"verdicts": verdicts, "ours": {r["claim"]: r["ours"] for r in rows},
            "reproduced": sum(v == "reproduced" for v in verdicts.values()), "claims": len(rows),
            "together": all(verdicts.get(c) == "reproduced" for c in TOGETHER)}


def run_all(base, out_dir, names=None, progress=None) -> dict:
    """The whole paper study for each reading (figures off); writes out_dir/<name>/ and readings.json."""
    import json
    from pathlib import Path
    from hil.study.paper import run_study
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scores = {}
    for name in names or list(READINGS):
        res = run_study(base, out / name, progress=progress, figures=False, kernel=kernel(name))
        sc = score(res)
        s1 = res["sweep"]
        c = {s["name"]: s["metrics"] for s in res["scenarios"]}
        sc["key_numbers"] = {"T_star_s": s1["transition_T"], "T_star_2x_s": res["sweep_2x_backlash"]["transition_T"],
                             "eta_el_T0.2": c["cross T=0.2 s"]["eta_el"], "eta_el_T1": c["cross T=1 s"]["eta_el"],
                             "err_max_T0.2_mdeg": c["cross T=0.2 s"]["err_max_mdeg"],
                             "err_max_ideal_mdeg": c["ideal"]["err_max_mdeg"],
                             "err_max_none_mdeg": c["none"]["err_max_mdeg"],
                             "standstill_T0.2_mdeg": c["cross T=0.2 s"]["standstill_pp_mdeg"],
                             "opp_T1": c["cross T=1 s"]["opp_fraction"]}
        scores[name] = sc
    (out / "readings.json").write_text(json.dumps(scores, indent=2))
    return scores


def table(scores: dict) -> str:
    """Markdown: one row per claim, one column per reading, and the TOGETHER line."""
    names = list(scores)
    claims_ = list(next(iter(scores.values()))["verdicts"])
    lines = ["| claim | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    for c in claims_:
        lines.append(f"| {c} | " + " | ".join(scores[n]["verdicts"][c] for n in names) + " |")
    lines.append("| **reproduced** | " + " | ".join(f"{scores[n]['reproduced']} of {scores[n]['claims']}"
                                                   for n in names) + " |")
    lines.append("| **Figs. 7-10 together** | " + " | ".join("yes" if scores[n]["together"] else "no"
                                                            for n in names) + " |")
    return "\n".join(lines)


def collect(out_dir) -> dict:
    """Scores of the studies already in out_dir/<reading>/results.json (as run_all wrote them)."""
    import json
    from pathlib import Path
    out = {}
    for name in READINGS:
        f = Path(out_dir) / name / "results.json"
        if f.exists():
            out[name] = score(json.loads(f.read_text()))
    return out
