"""Every figure the project draws: labelled axes with units, a title, theta defined where it is
shown, efficiency never clipped, legends covering no curve (issue 14 item 6)."""
import re
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from matplotlib.figure import Figure

from hil.bench import report
from hil.params import Params
from hil.sim.loop import simulate_batch
from hil.study import figures
from hil.study.paper import scenario

UNIT = re.compile(r"\[[^\]]+\]")


def _capture(draw):
    """Run ``draw()`` and return the figures it saved, by file name (drawn, not closed)."""
    figs = {}
    real = Figure.savefig

    def grab(self, fname, *a, **kw):
        self.canvas.draw()
        figs[Path(fname).name] = self
        return real(self, fname, *a, **kw)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Figure, "savefig", grab)
        mp.setattr(matplotlib.pyplot, "close", lambda *a, **k: None)
        draw()
    return figs


def _results():
    T = [0.0, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0]
    eta = [0.86, 0.85, 1.12, 0.84, 0.79, 0.60, 0.37]   # 112 %: seen in sensitivity samples
    s = {"backlash_deg": 0.017, "T": T, "eta_el": eta, "transition_T": 0.27,
         "torque1_peak_pct": [9, 10, 8, 8, 9, 10, 10], "torque2_peak_pct": [9, 10, 8, 8, 9, 10, 10],
         "mutual_peak_pct": [0, 0, 0, 1, 1.5, 3, 5.8]}
    return {"sweep": s, "sweep_2x_backlash": dict(s, backlash_deg=0.034, transition_T=0.38)}


@pytest.fixture(scope="module")
def traces():
    base = Params()
    ps = [scenario(base, "ideal"), scenario(base, "none"), scenario(base, "bias", delta_deg=0.005),
          scenario(base, "cross", T=0.2), scenario(base, "cross", T=1.0)]
    trs = simulate_batch(ps, n_steps=12000)   # 12 s: past the first reversal, eta_el > 100 %
    return dict(zip(["ideal", "none", "bias delta=0.005 deg", "cross T=0.2 s", "cross T=1 s"], trs))


@pytest.fixture(scope="module")
def study_figs(tmp_path_factory, traces):
    out = tmp_path_factory.mktemp("figs")
    written = []
    figs = _capture(lambda: written.extend(figures.write_all(out, _results(), traces)))
    assert len(written) == 7 and all(p.exists() for p in written)
    return figs


@pytest.fixture(scope="module")
def demo_fig(tmp_path_factory, traces):
    tr = traces["cross T=0.2 s"]
    k = np.arange(len(tr.t))
    ser = {"k": k, "w1": tr.w1_ref, "w2": tr.w2_ref, "r1": tr.w1_ref, "r2": tr.w2_ref}
    res = {"_trace": tr, "_series": ser, "clock": "lockstep", "pass": True}
    figs = _capture(lambda: report.plot(res, tmp_path_factory.mktemp("demo") / "plots.png"))
    return figs


def _title(fig):
    st = fig._suptitle.get_text() if fig._suptitle is not None else ""
    return st or next((a.get_title() for a in fig.axes if a.get_title()), "")


def _texts(fig):
    out = [_title(fig)]
    for a in fig.axes:
        out += [a.get_title(), a.get_xlabel(), a.get_ylabel()]
        if a.get_legend() is not None:
            out += [t.get_text() for t in a.get_legend().get_texts()]
    return out


def _check_labels(name, fig):
    assert _title(fig), f"{name}: no title"
    for a in fig.axes:
        if not a.get_lines():
            continue
        assert UNIT.search(a.get_ylabel()), f"{name}: y label {a.get_ylabel()!r} has no [unit]"
        shared = [a] + [b for b in fig.axes if a.get_shared_x_axes().joined(a, b)]
        assert any(UNIT.search(b.get_xlabel()) for b in shared), f"{name}: an x axis has no label with a unit"
    texts = " ".join(_texts(fig))
    if "theta" in texts.lower():
        assert re.search(r"theta\S*\s*=", texts), f"{name}: theta shown but not defined"


def test_every_figure_has_labelled_axes_units_and_a_title(study_figs, demo_fig):
    figs = {**study_figs, **demo_fig}
    assert len(figs) == 8
    for name, fig in figs.items():
        _check_labels(name, fig)


def test_study_titles_name_the_paper_figure_they_mirror(study_figs):
    for name, fig in study_figs.items():
        t = _title(fig)
        assert re.search(r"Fig\. \d+|no figure in the paper", t), f"{name}: title {t!r}"


def test_efficiency_axes_never_clip_the_trace(study_figs):
    for name, fig in study_figs.items():
        for a in fig.axes:
            if "eta" not in a.get_ylabel():
                continue
            lo, hi = a.get_ylim()
            for ln in a.get_lines():
                y = np.asarray(ln.get_ydata(), dtype=float)
                y = y[np.isfinite(y)]
                if y.size:
                    assert y.max() <= hi and y.min() >= lo, f"{name}: {ln.get_label()} clipped at {hi}"


def test_legends_cover_no_curve(study_figs):
    for name, fig in study_figs.items():
        boxes = [a.get_legend().get_window_extent() for a in fig.axes if a.get_legend() is not None]
        assert boxes, name
        for a in fig.axes:
            for ln in a.get_lines():
                xy = ln.get_transform().transform(np.asarray(ln.get_xydata(), dtype=float))
                for bb in boxes:
                    inside = bb.contains_points(xy) if hasattr(bb, "contains_points") else \
                        (xy[:, 0] >= bb.x0) & (xy[:, 0] <= bb.x1) & (xy[:, 1] >= bb.y0) & (xy[:, 1] <= bb.y1)
                    assert not np.any(inside), f"{name}: the legend covers {ln.get_label()!r}"
