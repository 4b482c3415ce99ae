"""pytest plugin: put the backlash HIL bench into your own test suite.

Registered as the ``pytest11`` entry point ``backlash_hil`` (installed with the package; disable
with ``-p no:backlash_hil``).  Fixtures, all function-scoped, every one named ``hil_*``:

=================  =====================================================================
``hil_config``     :class:`HilConfig` from the command line / ini (override it per module)
``hil_params``     :class:`hil.params.Params` (``--hil-params FILE``; ``@pytest.mark.hil_params``)
``hil_channel``    the bench channel (a fresh private channel per test on ``virtual``)
``hil_bus``        a python-can bus on that channel, for the test's own frames
``hil_plant``      a running :class:`hil.bench.plant_node.PlantNode` (the virtual plant, a thread)
``hil_board``      a running :class:`hil.bench.board_node.BoardNode` (the integer firmware model) or,
                   with ``--hil-board external``, an :class:`ExternalBoard` (a real board, or
                   one in another process, is expected on the channel)
``hil_harness``    :class:`Harness`: ``run("harmonic", cycles=N) -> hil.bench.harness.BenchResult``;
                   ``run(..., faults=[hil.faults.campaign.Fault(...)])`` injects faults (docs/faults.md)
=================  =====================================================================

Example (see docs/pytest-plugin section in docs/socketcan-ci.md)::

    def test_board_tracks_the_harmonic_guidance(hil_harness):
        res = hil_harness.run("harmonic", cycles=400)
        assert res.passed, hil_harness.explain(res)

    # pytest                                                  (all in-process, virtual bus)
    # pytest --hil-interface socketcan --hil-channel vcan0    (real SocketCAN)
    # pytest --hil-interface socketcan --hil-channel can0 --hil-board external   (your board)

Nothing heavy is imported until a ``hil_*`` fixture is used, so the plugin costs nothing in
suites that do not use it.  Node threads that raise fail the test that used them.
"""
from __future__ import annotations

import dataclasses
import itertools
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import pytest

__all__ = ["ExternalBoard", "Harness", "HilConfig", "SCENARIOS", "python_can_config"]

SCENARIOS = ("harmonic", "hold")
BOARD_KINDS = ("model", "external", "qemu-m4")
_OPTIONS = (
    # name, default, help
    ("interface", None, "python-can interface of the bench bus (virtual, socketcan, udp_loopback, ...; default: "
                        "python-can's configuration -- CAN_INTERFACE, its config files -- else virtual)"),
    ("channel", None, "bench channel (default: python-can's configuration, else a private channel per test on "
                      "virtual; vcan0 otherwise)"),
    ("bitrate", None, "bus bitrate [bit/s] (default: python-can's configuration; lockstep log stamps: 1 Mbit/s)"),
    ("can-config", None, "a python-can config file (as --can-config of the CLI)"),
    ("can-context", None, "the section of the python-can config file to use"),
    ("board", "model", "model: run the integer board model in-process; external: a board is on the channel; "
                       "qemu-m4: the C board as firmware on QEMU's Cortex-M4 (docs/pil.md)"),
    ("params", None, "parameter TOML file (default: built-in parameters)"),
    ("clock", "lockstep", "plant clock: lockstep or realtime"),
    ("start-timeout", "20", "seconds to wait for the plant and board heartbeats"),
    ("secoc-key", None, "SecOC key file (32 hex digits): authenticated run control (RUN/STOP) on the harness, "
                        "the plant and the board; an external board needs the same key (docs/can-protocol.md)"),
)


@dataclass(frozen=True)
class HilConfig:
    """What the ``hil_*`` fixtures build.  Override the ``hil_config`` fixture to change it."""
    interface: str = "virtual"
    channel: str | None = None
    board: str = "model"
    params_path: str | None = None
    clock: str = "lockstep"
    start_timeout: float = 20.0
    bus_kwargs: dict = dataclasses.field(default_factory=dict)
    cmd_timeout: float = 1.0          # lockstep plant: wait this long for a command (lower it for fault runs)
    bitrate: int | None = None
    secoc_key: str | None = None      # key file: SecOC run control on every node (hil.wire.secoc)

    def __post_init__(self):
        if self.board not in BOARD_KINDS:
            raise ValueError(f"hil board must be one of {BOARD_KINDS}, got {self.board!r}")
        if self.clock not in ("lockstep", "realtime"):
            raise ValueError(f"hil clock must be lockstep or realtime, got {self.clock!r}")
        if not self.start_timeout > 0:
            raise ValueError(f"hil start timeout must be > 0 s, got {self.start_timeout!r}")
        if self.bitrate is not None and not (isinstance(self.bitrate, int) and self.bitrate > 0):
            raise ValueError(f"hil bitrate must be a positive integer [bit/s], got {self.bitrate!r}")
        if self.secoc_key is not None:
            from hil.wire.secoc import load_key
            load_key(self.secoc_key)         # a missing or malformed key file: one line naming it, now

    def secoc(self):
        """A new :class:`hil.wire.secoc.SecOC` for one node's run control, or None without a key."""
        if self.secoc_key is None:
            return None
        from hil.wire.secoc import for_run_control, load_key
        return for_run_control(load_key(self.secoc_key))

    def replace(self, **kw) -> "HilConfig":
        return dataclasses.replace(self, **kw)


@dataclass(frozen=True)
class ExternalBoard:
    """A board this plugin does not run: it must be on ``channel`` and answer the plant."""
    interface: str
    channel: str


# ---------------------------------------------------------------------------- pytest hooks
def pytest_addoption(parser):
    g = parser.getgroup("backlash-hil", "backlash-hil bench fixtures (hil_*)")
    for name, default, help_ in _OPTIONS:
        ini = "hil_" + name.replace("-", "_")
        g.addoption(f"--hil-{name}", dest=ini, default=None, help=f"{help_} (ini: {ini})")
        parser.addini(ini, help_, default=default)


def pytest_configure(config):
    key = _opt(config, "secoc-key")
    if key:                    # a bad key file is a usage error of the whole session, named at once
        from hil.wire.secoc import load_key
        try:
            load_key(key)
        except ValueError as e:
            raise pytest.UsageError(f"--hil-secoc-key: {e}") from None
    config.addinivalue_line(
        "markers", "hil_params(**sections): parameter overrides for the hil_* fixtures, "
                   "e.g. @pytest.mark.hil_params(controller={'compensator': 'bias'})")


def _opt(config, name: str):
    key = "hil_" + name.replace("-", "_")
    v = config.getoption(key)
    return v if v is not None else config.getini(key)


def python_can_config(interface=None, channel=None, bitrate=None, config_file=None, context=None) -> dict:
    """The bus configuration as the CLI finds it (``hil.wire.transport.make_bus``): the explicit values,
    then ``config_file`` / ``context``, then python-can's own sources (CAN_* environment, its config
    files); ``{"interface": "virtual"}`` plus the explicit values when nothing configures an interface."""
    import can
    explicit = {k: v for k, v in dict(interface=interface, channel=channel, bitrate=bitrate).items() if v is not None}
    if config_file is not None and not os.path.isfile(config_file):
        raise pytest.UsageError(f"--hil-can-config: python-can config file not found: {config_file}")
    try:
        return dict(can.util.load_config(path=config_file, config=dict(explicit), context=context))
    except can.exceptions.CanInterfaceNotImplementedError:
        return {"interface": "virtual", **explicit}


@pytest.fixture
def hil_config(pytestconfig) -> HilConfig:
    """The bench configuration from ``--hil-*`` options or ``hil_*`` ini values, and python-can's own
    configuration (CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE, its config files) for what they leave open."""
    bitrate = _opt(pytestconfig, "bitrate")
    try:
        bitrate = int(bitrate) if bitrate not in (None, "") else None
    except ValueError:
        raise pytest.UsageError(f"--hil-bitrate must be an integer [bit/s], got {bitrate!r}") from None
    cfg = python_can_config(_opt(pytestconfig, "interface") or None, _opt(pytestconfig, "channel") or None,
                            bitrate, _opt(pytestconfig, "can-config") or None, _opt(pytestconfig, "can-context") or None)
    extra = {k: v for k, v in cfg.items() if k not in ("interface", "channel", "bitrate")}
    try:
        return HilConfig(interface=cfg["interface"], channel=cfg.get("channel"), bitrate=cfg.get("bitrate"),
                         bus_kwargs=extra, board=_opt(pytestconfig, "board"),
                         params_path=_opt(pytestconfig, "params"), clock=_opt(pytestconfig, "clock"),
                         start_timeout=float(_opt(pytestconfig, "start-timeout")),
                         secoc_key=_opt(pytestconfig, "secoc-key") or None)
    except ValueError as e:
        raise pytest.UsageError(f"backlash-hil: {e}") from None


@pytest.fixture
def hil_params(hil_config, request):
    """Parameters: the file of ``--hil-params`` (or the defaults), then ``hil_params`` marker overrides."""
    from hil.params import Params
    p = Params.load(hil_config.params_path) if hil_config.params_path else Params()
    for m in reversed(list(request.node.iter_markers("hil_params"))):
        if m.args:
            raise pytest.UsageError("hil_params takes keyword arguments only: "
                                    "@pytest.mark.hil_params(controller={...})")
        p = p.replace(**m.kwargs)
    return p


_seq = itertools.count()


@pytest.fixture
def hil_channel(hil_config) -> str:
    if hil_config.channel:
        return hil_config.channel
    if hil_config.interface == "virtual":
        return f"hil-pytest-{os.getpid()}-{next(_seq)}"
    return "vcan0"


def _open(cfg: HilConfig, channel: str):
    from hil.wire.transport import make_bus
    return make_bus(interface=cfg.interface, channel=channel, bitrate=cfg.bitrate, **cfg.bus_kwargs)


@pytest.fixture
def hil_bus(hil_config, hil_channel):
    """A python-can bus on the bench channel (closed after the test)."""
    bus = _open(hil_config, hil_channel)
    yield bus
    bus.shutdown()


class _FaultContext:
    """The cycle clock and the fault wrappers of one test's buses (they pass every frame until a run arms them)."""

    def __init__(self):
        from hil.faults.injection import CycleClock, FaultPlan
        self.clock = CycleClock()
        self.empty = FaultPlan([])
        self.buses = {}

    def wrap(self, bus, role: str):
        from hil.faults.injection import FaultyBus
        fb = FaultyBus(bus, self.empty, role, self.clock)
        self.buses[role] = fb
        return fb


@pytest.fixture
def _hil_faults():
    return _FaultContext()


class _NodeThread:
    """A node's ``serve()`` in a daemon thread on its own (fault-wrapped) bus; errors fail the test."""

    def __init__(self, make_node, cfg: HilConfig, channel: str, faults: _FaultContext, role: str):
        from hil.bench.runner import NodeThread
        self.stop = threading.Event()
        self.bus = faults.wrap(_open(cfg, channel), role)
        try:
            self.node = make_node(self.bus, self.stop)
        except BaseException:
            self.bus.shutdown()
            raise
        self.thread = NodeThread(self.node, name=f"hil-{type(self.node).__name__}")

    def close(self):
        ended = self.thread.close(10.0)
        self.bus.shutdown()
        if self.thread.errors:
            e = self.thread.errors[0]
            raise RuntimeError(f"{type(self.node).__name__} thread failed: {e!r}") from e
        if not ended:
            raise RuntimeError(f"{type(self.node).__name__} thread did not stop within 10 s")


@pytest.fixture
def hil_plant(hil_config, hil_params, hil_channel, _hil_faults):
    """The virtual plant on the bench channel (waits for the harness's RUN)."""
    from hil.bench.plant_node import PlantNode
    t = _NodeThread(lambda bus, stop: PlantNode(bus, hil_params, hil_config.clock, stop_event=stop,
                                                cmd_timeout=hil_config.cmd_timeout, secoc=hil_config.secoc()),
                    hil_config, hil_channel, _hil_faults, "plant")
    yield t.node
    t.close()


@pytest.fixture
def hil_board(hil_config, hil_params, hil_channel, _hil_faults):
    """The integer board model on the bench channel, or an :class:`ExternalBoard` placeholder."""
    if hil_config.board == "external":
        yield ExternalBoard(hil_config.interface, hil_channel)
        return
    from hil.bench.board_node import BoardNode
    if hil_config.board == "qemu-m4":
        from hil.serial.pil import QemuBoardNode as BoardNode      # noqa: N813 (same interface)
    t = _NodeThread(lambda bus, stop: BoardNode(bus, hil_params, sync=hil_config.clock == "lockstep",
                                                stop_event=stop, secoc=hil_config.secoc()), hil_config, hil_channel,
                    _hil_faults, "board")
    yield t.node
    t.close()


class Harness:
    """The harness on the bench channel: runs scenarios against the plant and board fixtures."""

    def __init__(self, cfg: HilConfig, params, bus, out_dir: Path, plant, board,
                 faults: _FaultContext | None = None, channel: str | None = None):
        self.faults = faults
        self.channel = channel
        self.config = cfg
        self.params = params
        self.bus = bus
        self.out_dir = Path(out_dir)
        self.plant = plant
        self.board = board
        self.runs = 0
        self._baselines: dict = {}

    def scenario_params(self, scenario: str):
        """The parameters of a scenario: ``harmonic`` = phi_c = A sin(w t) of ``[guidance]``;
        ``hold`` = the same with A = 0 (hold the zero position)."""
        if scenario == "harmonic":
            return self.params
        if scenario == "hold":
            return self.params.replace(guidance={"amplitude_deg": 0.0})
        raise ValueError(f"unknown scenario {scenario!r} (known: {', '.join(SCENARIOS)})")

    def run(self, scenario: str = "harmonic", cycles: int | None = None, *, record: bool = True,
            report: bool = False, lead: int = 4, max_miss_rate: float = 1e-3, faults=None, seed: int = 1,
            baseline: bool = True):
        """One run of ``scenario`` for ``cycles`` control cycles (default: ``[guidance] periods``).

        ``faults``: :class:`hil.faults.campaign.Fault` list (or a ``FaultPlan``) injected into the
        plant's, board's and harness's frames during this run (cycles count from the run's
        start); ``results["faults"]`` then holds the injection counts and the nodes' watchdog
        reports in the schema of ``backlash-hil faults`` (docs/faults.md), and
        ``results["assessment"]`` the same assessment as ``backlash-hil faults``
        (:func:`hil.faults.assessment.assess`; ``safe`` and ``recovered`` against a fault-free
        baseline of the same scenario and length, run once per harness when ``baseline``):
        :meth:`fault_verdict` sums it up.
        Returns :class:`hil.bench.harness.BenchResult` (``.passed``, ``.results``, ``.files``);
        raises :class:`hil.bench.harness.BenchError` if the nodes are not there.
        """
        params = self.scenario_params(scenario)
        hooks = self._arm(faults, seed)
        if not hooks:
            return self._run(scenario, params, cycles, lead, record, report, max_miss_rate, ())
        from hil.faults.assessment import FaultRun, Probe, ProbeHook, assess
        base = self._baseline(scenario, params, cycles, lead) if baseline else None
        probe = Probe()
        res = self._run(scenario, params, cycles, lead, record, report, max_miss_rate,
                        hooks + (ProbeHook(probe, self.faults.clock),))
        res.results["assessment"] = assess(FaultRun(hooks[0].plan, res.results, probe, res.record), params, base)
        return res

    def _run(self, scenario, params, cycles, lead, record, report, max_miss_rate, hooks):
        from hil.bench.runner import Attached, run_bench
        self.runs += 1
        out = self.out_dir / f"run{self.runs}-{scenario}"
        topo = Attached(self.bus, plant=self.plant, board=self.board, start_timeout=self.config.start_timeout)
        sec = self.config.secoc()
        return run_bench(params, topo, out, clock=self.config.clock, n_cycles=cycles, lead=lead, record=record,
                         report=report, max_miss_rate=max_miss_rate, hooks=hooks,
                         bitrate=self.config.bitrate or 1e6, host_kw={"secoc": sec} if sec is not None else None)

    def _baseline(self, scenario, params, cycles, lead):
        """The fault-free run of the same scenario and length (lockstep runs are deterministic), once."""
        from hil.faults.assessment import FaultRun, Probe, ProbeHook
        from hil.faults.injection import FaultPlan
        key = (scenario, cycles, lead)
        if key not in self._baselines:
            probe = Probe()
            hooks = self._arm(FaultPlan([]), 1, empty_ok=True) + (ProbeHook(probe, self.faults.clock),)
            res = self._run(f"{scenario}-baseline", params, cycles, lead, False, False, 1.0, hooks)
            self._baselines[key] = FaultRun(hooks[0].plan, res.results, probe, res.record)
        return self._baselines[key]

    @staticmethod
    def fault_verdict(res) -> dict:
        """detected / reported / safe / recovered of a run with faults, and ``handled`` (all four), from
        ``results["assessment"]`` (criteria: docs/faults.md)."""
        from hil.faults.assessment import row_passed
        a = res.results["assessment"]
        return {"detected": a["detected"], "reported": a["reported"], "safe": a["safe"],
                "recovered": a["recovered"], "handled": row_passed(a)}

    def _arm(self, faults, seed, empty_ok: bool = False) -> tuple:
        if not faults and not empty_ok:
            return ()
        from hil.faults.injection import FaultArm, FaultPlan
        if self.faults is None:
            raise ValueError("this harness has no fault wrappers")
        plan = faults if isinstance(faults, FaultPlan) else FaultPlan(faults, seed=seed)
        for f in plan.faults:
            if f.sender == "board" and isinstance(self.board, ExternalBoard):
                raise ValueError(f"cannot inject {f.describe()}: the board is external (only the plant's "
                                 f"and the harness's frames can be disturbed)")
        return (FaultArm(plan, self.faults.buses, self.faults.clock, lambda: _open(self.config, self.channel),
                         seed),)

    @staticmethod
    def explain(res) -> str:
        """The failed checks of a result, one per line (for ``assert res.passed, explain(res)``)."""
        bad = [c for c in res.results["checks"] if c["ok"] is False]
        return "\n".join(f"{c['name']}: {c['detail']}" for c in bad) or "all checks passed"


@pytest.fixture
def hil_harness(hil_config, hil_params, hil_channel, hil_plant, hil_board, tmp_path, _hil_faults):
    """:class:`Harness` with the plant and board fixtures running; output under ``tmp_path``."""
    bus = _hil_faults.wrap(_open(hil_config, hil_channel), "host")
    yield Harness(hil_config, hil_params, bus, tmp_path / "hil", hil_plant, hil_board, _hil_faults,
                  hil_channel)
    bus.shutdown()
