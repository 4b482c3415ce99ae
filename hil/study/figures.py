"""PNG figures of the paper study, like the paper's Figures 6 to 10 (matplotlib, Agg)."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

__all__ = ["drive_figure", "sweep_figures", "write_all"]

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hil.sim import metrics as mx  # noqa: E402

DEG = 180.0 / math.pi


def _decimate(n: int, target: int = 4000) -> slice:
    return slice(None, None, max(1, n // target))


#: what each drive figure mirrors in the paper (named in its title)
MIRRORS = {
    "fig05a_ideal.png": "the reference characteristic of Sec. 2 (no figure in the paper)",
    "fig05b_none.png": "the drive with backlash of Sec. 2 (no figure in the paper)",
    "fig06_bias.png": "the paper's Fig. 6",
    "fig07_cross_T0.2.png": "the paper's Fig. 7",
    "fig08_cross_T1.0.png": "the paper's Fig. 8",
}
#: legends go right of the axes (past a twin axis' label): inside, they cover some curve
OUTSIDE = dict(loc="upper left", bbox_to_anchor=(1.09, 1.0), fontsize=8, borderaxespad=0.0)
#: the definition of theta printed on every figure that shows it
THETA_DEF = r"$\theta = \varphi_c - \varphi_{obj}$ (dynamic error)"


def drive_figure(path: Path, trace, title: str, mirrors: str = "") -> None:
    """a) guidance, output and error; b) motor torques and total; c) efficiency over time.

    ``mirrors`` names the paper figure this one is like (appended to the title).
    """
    pp = trace.params.plant
    sl = _decimate(len(trace.t))
    t = trace.t[sl]
    fig, ax = plt.subplots(3, 1, figsize=(12, 9), sharex=True)
    ax[0].plot(t, trace.phi_c[sl] * DEG, label=r"$\varphi_c$ guidance")
    ax[0].plot(t, trace.phi_load[sl] * DEG, "--", label=r"$\varphi_{obj}$ output")
    ax[0].set_ylabel("angle [deg]")
    a2 = ax[0].twinx()
    a2.plot(t, trace.theta[sl] * DEG * 1e3, color="C3", lw=0.8, label=THETA_DEF)
    a2.set_ylabel(r"$\theta$ [mdeg]", color="C3")
    h1, l1 = ax[0].get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    ax[0].legend(h1 + h2, l1 + l2, **OUTSIDE)
    ax[0].set_title("a) guidance, output and dynamic error")
    fig.suptitle(title + (f" - like {mirrors}" if mirrors else ""))
    m1 = trace.tau_m1[sl] / pp.T_rated * 100
    m2 = trace.tau_m2[sl] / pp.T_rated * 100
    ax[1].plot(t, m1, label="motor 1")
    ax[1].plot(t, m2, label="motor 2")
    ax[1].plot(t, m1 + m2, "k", lw=0.8, label="total")
    ax[1].set_ylabel("motor torque [% of T_rated]")
    ax[1].legend(**OUTSIDE)
    ax[1].set_title("b) motor torques (k i) and total")
    te, eta = mx.efficiency_over_time(trace)
    ax[2].plot(te[sl], 100 * eta[sl])
    ax[2].axhline(100, color="gray", ls=":", lw=0.8)
    top = np.nanmax(100 * eta) if np.any(np.isfinite(eta)) else 100.0
    ax[2].set_ylim(0, max(105.0, 1.05 * top))   # never clip the trace: above 100 % the load returns energy
    ax[2].set_ylabel(r"$\eta_{el}$ [%]")
    ax[2].set_xlabel("t [s]")
    ax[2].set_title(r"c) efficiency $\eta_{el}$ = $\Sigma|P_{load}|$ / $\Sigma(|P_{el1}| + |P_{el2}|)$ over a moving "
                    "window of 1/20 guidance period (above 100 %: the load returns stored energy)", fontsize=10)
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _eta_top(etas) -> float:
    """Upper limit of an efficiency axis [%]: 105, or above the largest value (never clip)."""
    v = [100 * e for e in etas if e is not None and np.isfinite(e)]
    return max([105.0] + [1.05 * x for x in v])


def sweep_figures(out: Path, results: dict) -> None:
    s1, s2 = results["sweep"], results["sweep_2x_backlash"]
    fig, ax = plt.subplots(figsize=(10, 5))
    ax.plot(s1["T"], np.array(s1["eta_el"]) * 100, "o-", label=f"backlash {s1['backlash_deg']:g} deg")
    ax.plot(s2["T"], np.array(s2["eta_el"]) * 100, "s--", label=f"backlash {s2['backlash_deg']:g} deg (2x)")
    for s, c in ((s1, "C0"), (s2, "C1")):
        if s["transition_T"] is not None:
            ax.axvline(s["transition_T"], color=c, ls=":", lw=1,
                       label=f"transition T* = {s['transition_T']:.3g} s ({s['backlash_deg']:g} deg)")
    ax.set_xlabel("T1 = T2 [s]")
    ax.set_ylabel(r"$\eta_{el}$ [%]")
    ax.set_ylim(0, _eta_top(s1["eta_el"] + s2["eta_el"]))
    ax.grid(alpha=0.3)
    ax.legend(**OUTSIDE)
    ax.set_title("Efficiency vs the cross scheme's time constant - like the paper's Fig. 9")
    fig.tight_layout()
    fig.savefig(out / "fig09_efficiency_vs_T.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 6))
    T = np.array(s1["T"])
    ax.plot(T, np.array(s1["eta_el"]) * 100, "k-o", label=r"$\eta_{el}$ [%]")
    ax.set_ylabel(r"$\eta_{el}$ [%]")
    ax.set_ylim(0, _eta_top(s1["eta_el"]))
    a2 = ax.twinx()
    a2.plot(T, s1["torque1_peak_pct"], "C0-^", label="motor 1 peak torque")
    a2.plot(T, s1["torque2_peak_pct"], "C1-v", label="motor 2 peak torque")
    a2.plot(T, s1["mutual_peak_pct"], "C3-s", label="peak mutual (opposing) torque")
    a2.set_ylabel("peak torque [% of T_rated (motor), N T_rated (mutual)]")
    if s1["transition_T"] is not None:
        ax.axvline(s1["transition_T"], color="gray", ls=":", label=f"transition T* = {s1['transition_T']:.3g} s")
    ax.set_xlabel("T1 = T2 [s]")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    # below the axes: inside, any corner covers some curve for some calibration
    ax.legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title("Efficiency and motor torques vs T - like the paper's Fig. 10")
    fig.tight_layout()
    fig.savefig(out / "fig10_efficiency_torques_vs_T.png", dpi=110)
    plt.close(fig)


def write_all(out: Path, results: dict, traces: dict) -> list[Path]:
    """Write every figure; ``traces`` maps scenario names to traces."""
    out = Path(out)
    written = []
    names = list(traces)
    pick = {
        "fig06_bias.png": next((n for n in names if n.startswith("bias")), None),
        "fig07_cross_T0.2.png": "cross T=0.2 s",
        "fig08_cross_T1.0.png": "cross T=1 s",
        "fig05b_none.png": "none",
        "fig05a_ideal.png": "ideal",
    }
    for fname, name in pick.items():
        if name in traces:
            drive_figure(out / fname, traces[name], name, MIRRORS[fname])
            written.append(out / fname)
    sweep_figures(out, results)
    written += [out / "fig09_efficiency_vs_T.png", out / "fig10_efficiency_torques_vs_T.png"]
    return written
