"""The pytest plugin's fixtures on real SocketCAN (vcan0 in the guest): the documented example,
"run the harmonic scenario against the board on vcan0 and assert it passes", with the board
model run by the plugin and with an external board (here: a board node the test starts itself,
standing in for a real board; the plugin only sees its frames)."""
from __future__ import annotations

import threading

import can
import pytest

from hil.bench.board_node import BoardNode

pytestmark = pytest.mark.vcan


@pytest.fixture
def hil_config(hil_config, vcan_channel):
    return hil_config.replace(interface="socketcan", channel=vcan_channel)


def test_harmonic_scenario_passes_against_the_board_model_on_vcan0(hil_harness, hil_channel):
    assert hil_channel == "vcan0"
    res = hil_harness.run("harmonic", cycles=200)
    assert res.passed, hil_harness.explain(res)
    assert res.results["shadow"]["checked"] == 200


@pytest.fixture
def external_board(hil_params, vcan_channel):
    bus = can.Bus(interface="socketcan", channel=vcan_channel)
    stop = threading.Event()
    node = BoardNode(bus, hil_params, sync=True, stop_event=stop)
    t = threading.Thread(target=node.serve, daemon=True)
    t.start()
    yield node
    stop.set()
    t.join(5)
    bus.shutdown()


class TestExternalBoard:
    @pytest.fixture
    def hil_config(self, hil_config):
        return hil_config.replace(board="external")

    def test_harmonic_scenario_passes_against_it_on_vcan0(self, external_board, hil_board, hil_harness):
        from hil.pytest_plugin import ExternalBoard
        assert hil_board == ExternalBoard("socketcan", "vcan0")      # the plugin runs no board
        res = hil_harness.run("harmonic", cycles=200)
        assert res.passed, hil_harness.explain(res)
        assert external_board.steps == 200                           # the test's board did the work
