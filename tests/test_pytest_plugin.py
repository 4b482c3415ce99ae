"""The pytest plugin (hil/pytest_plugin.py, entry point pytest11 ``backlash_hil``): the example of
docs/socketcan-ci.md runs in a pytest subprocess (so the entry point itself is what loads the
plugin), passes with the board model, and fails when no board is on the channel."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "socketcan-ci.md"


def doc_example() -> str:
    m = re.search(r"```python\n# example: tests/test_my_bench.py\n(.*?)```", DOC.read_text(), re.S)
    assert m, "the plugin example is missing from docs/socketcan-ci.md"
    return m.group(1)


def test_the_entry_point_registers_the_plugin():
    from importlib.metadata import entry_points
    eps = [e for e in entry_points(group="pytest11") if e.name == "backlash_hil"]
    assert len(eps) == 1 and eps[0].value == "hil.pytest_plugin"


def test_doc_example_passes_with_the_board_model(pytester):
    pytester.makepyfile(test_my_bench=doc_example())
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider")
    r.assert_outcomes(passed=2)


def test_doc_example_fails_without_a_board(pytester):
    pytester.makepyfile(test_my_bench=doc_example())
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-board", "external",
                                      "--hil-start-timeout", "1.5", "-k", "harmonic")
    r.assert_outcomes(failed=1)
    r.stdout.fnmatch_lines(["*BenchError: no board heartbeat on the bus within 1.5 s*"])


def test_fixtures_options_and_markers(pytester):
    pytester.makepyfile(test_fx="""
        import pytest
        from hil.bench.plant_node import PlantNode
        from hil.bench.board_node import BoardNode
        from hil.pytest_plugin import ExternalBoard

        def test_model_nodes(hil_plant, hil_board, hil_channel, hil_config):
            assert isinstance(hil_plant, PlantNode) and isinstance(hil_board, BoardNode)
            assert hil_config.interface == "virtual" and hil_channel.startswith("hil-pytest-")

        @pytest.mark.hil_params(plant={"backlash_deg": 0.25}, controller={"compensator": "cross"})
        def test_marker(hil_params, hil_board):
            assert hil_params.plant.backlash_deg == 0.25
            assert hil_board.params is hil_params

        def test_bus_sees_the_board_heartbeat(hil_board, hil_bus):
            from hil.wire import protocol as P
            ids = set()
            for _ in range(50):
                m = hil_bus.recv(0.1)
                if m is not None:
                    ids.add(m.arbitration_id)
                if P.default_protocol().ID_BOARD_HB in ids:
                    break
            assert P.default_protocol().ID_BOARD_HB in ids

        def test_unknown_scenario(hil_harness):
            with pytest.raises(ValueError, match="unknown scenario 'sprint'"):
                hil_harness.run("sprint", cycles=10)
    """)
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider")
    r.assert_outcomes(passed=4)
    bad = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-board", "fpga", "-k", "model")
    bad.assert_outcomes(errors=1)
    bad.stdout.fnmatch_lines(["*hil board must be one of*"])


def test_plugin_can_be_disabled(pytester):
    pytester.makepyfile(test_off="def test_x(hil_harness):\n    pass\n")
    r = pytester.runpytest_subprocess("-q", "-p", "no:backlash_hil")
    r.assert_outcomes(errors=1)
    r.stdout.fnmatch_lines(["*fixture 'hil_harness' not found*"])


def test_harness_run_injects_faults(pytester):
    pytester.makepyfile(test_fault="""
        import pytest
        from hil.faults.campaign import Fault

        @pytest.fixture
        def hil_config(hil_config):
            return hil_config.replace(cmd_timeout=0.05)

        def test_crc_burst_trips_the_watchdogs(hil_harness):
            burst = Fault("corrupt_crc", "PLANT_FEEDBACK", start=200, stop=230)
            res = hil_harness.run("harmonic", cycles=600, faults=[burst])
            f = res.results["faults"]
            assert f["injected"][0]["injected"] == 30
            assert res.results["nodes"]["board"]["bad_crc"] == 30
            assert set(f) == {"seed", "injected", "plant", "board", "lost_rx", "refused_tx", "babbled"}
            assert [e for e, *_ in f["plant"]["log"]] == ["trip", "recover"]
            assert [e for e, *_ in f["board"]["log"]] == ["trip", "recover"]
            assert not res.passed
            again = hil_harness.run("harmonic", cycles=300)       # the wrappers pass everything again
            assert "faults" not in again.results
            assert again.results["shadow"]["checked"] == 300

        def test_external_board_frames_cannot_be_disturbed(hil_harness, hil_config):
            assert hil_config.board == "external"
            with pytest.raises(ValueError, match="the board is external"):
                hil_harness.run("harmonic", cycles=10, faults=[Fault("drop", "BOARD_COMMAND", rate=0.1)])
    """)
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "-k", "crc_burst")
    r.assert_outcomes(passed=1)
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "-k", "external", "--hil-board", "external")
    r.assert_outcomes(passed=1)


@pytest.mark.slow
def test_plugin_100_runs_on_udp_loopback_without_a_failure(pytester):
    """Issue 13 item 12: the plugin on udp_loopback lost the last command in 2 of 30 runs (the plant's
    feedback past the end overtook the board's last command at the host); 6 of 30 here before the fix."""
    from hil.wire.transport import free_udp_block
    pytester.makepyfile(test_repeat="""
        import pytest

        @pytest.mark.parametrize("i", range(100))
        def test_run(hil_harness, i):
            res = hil_harness.run("harmonic", cycles=300, record=False)
            r = res.results
            assert res.passed, (hil_harness.explain(res), r["nodes"], r["shadow"]["unverifiable"],
                                r["shadow"]["missing_commands"])
            assert r["shadow"]["checked"] == 300
    """)
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-interface", "udp_loopback",
                                      "--hil-channel", f"127.0.0.1:{free_udp_block()}")
    r.assert_outcomes(passed=100)


def test_harness_fault_verdict_from_the_campaign_assessment(pytester):
    """Issue 14 item 4: the plugin returns detected / reported / safe / recovered from the same
    assessment as `backlash-hil faults` (against a fault-free baseline it runs once)."""
    pytester.makepyfile(test_verdict="""
        import pytest
        from hil.faults.campaign import Fault

        @pytest.fixture
        def hil_config(hil_config):
            return hil_config.replace(cmd_timeout=0.05)

        def test_crc_burst_is_handled(hil_harness):
            res = hil_harness.run("harmonic", cycles=1600, faults=[Fault("corrupt_crc", "PLANT_FEEDBACK",
                                                                         start=200, stop=230)])
            v = hil_harness.fault_verdict(res)
            assert v == {"detected": True, "reported": True, "safe": True, "recovered": True, "handled": True}, \\
                res.results["assessment"]
            assert res.results["assessment"]["detected_by"][0] == "board.bad_crc"

        def test_a_fault_only_the_harness_sees_is_not_reported(hil_harness, hil_config):
            res = hil_harness.run("harmonic", cycles=600, faults=[Fault("corrupt_crc", "BOARD_STATUS",
                                                                        start=100, stop=300)])
            v = hil_harness.fault_verdict(res)
            assert v["detected"] and not v["reported"] and not v["handled"]
    """)
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider")
    r.assert_outcomes(passed=2)


def test_bitrate_option_and_python_can_configuration(pytester, monkeypatch):
    """--hil-bitrate, and python-can's own configuration (CAN_* environment, --hil-can-config FILE)
    used as the CLI uses it, for what the --hil-* options leave open."""
    from hil.wire.transport import free_udp_block
    pytester.makepyfile(test_cfg="""
        import os

        def test_config(hil_config, hil_channel):
            assert hil_config.interface == os.environ["EXPECT_INTERFACE"]
            assert hil_channel == os.environ["EXPECT_CHANNEL"]
            assert hil_config.bitrate == int(os.environ["EXPECT_BITRATE"])

        def test_run(hil_harness):
            res = hil_harness.run("harmonic", cycles=200, record=False)
            assert res.passed, hil_harness.explain(res)
    """)
    ch = f"127.0.0.1:{free_udp_block()}"
    monkeypatch.setenv("CAN_INTERFACE", "udp_loopback")
    monkeypatch.setenv("CAN_CHANNEL", ch)
    monkeypatch.setenv("EXPECT_INTERFACE", "udp_loopback")
    monkeypatch.setenv("EXPECT_CHANNEL", ch)
    monkeypatch.setenv("EXPECT_BITRATE", "500000")
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-bitrate", "500000")
    r.assert_outcomes(passed=2)
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.delenv("CAN_CHANNEL")
    ch2 = f"127.0.0.1:{free_udp_block()}"
    ini = pytester.path / "my-can.ini"
    ini.write_text(f"[default]\ninterface = udp_loopback\nchannel = {ch2}\nbitrate = 250000\n")
    monkeypatch.setenv("EXPECT_CHANNEL", ch2)
    monkeypatch.setenv("EXPECT_BITRATE", "250000")
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-can-config", str(ini))
    r.assert_outcomes(passed=2)
    bad = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-bitrate", "fast", "-k", "config")
    bad.stdout.fnmatch_lines(["*--hil-bitrate must be an integer*"])


def test_secoc_key_option_authenticates_run_control_on_every_node(pytester):
    """--hil-secoc-key FILE: the harness, the plant and the board run under SecOC.  A plain STOP sent
    on the bench bus during a run (valid E2E, what any node on the bus can send) ends the run without
    the key, and is refused and counted with it."""
    pytester.makepyfile(test_sec="""
        import threading, time
        import can
        from hil.wire import protocol as P
        from hil.wire.secoc import PLAIN_RUN_CONTROL

        def test_run_with_a_spoofed_stop(hil_harness, hil_bus, hil_config):
            proto = P.default_protocol()
            tx, fid, stop = P.Sender(proto, [PLAIN_RUN_CONTROL]), proto.spec(PLAIN_RUN_CONTROL).frame_id, \\
                threading.Event()

            def attack():
                time.sleep(0.3)
                while not stop.wait(0.005):
                    hil_bus.send(can.Message(arbitration_id=fid, is_extended_id=False,
                                             data=tx.pack(PLAIN_RUN_CONTROL, P.STATE_STOP, 7)))
            t = threading.Thread(target=attack, daemon=True)
            t.start()
            try:
                res = hil_harness.run("harmonic", cycles=1500, record=False)
            finally:
                stop.set()
                t.join(2)
            checks = {c["name"]: c for c in res.results["checks"]}
            assert res.passed, hil_harness.explain(res)
            assert hil_config.secoc_key is not None
            assert "run-control frames refused" in checks["run control authenticated (SecOC)"]["detail"]
            for node in ("plant", "board"):
                assert res.results["nodes"][node]["secoc_unauthenticated"] > 0
    """)
    key = pytester.path / "bench.key"
    key.write_text("000102030405060708090a0b0c0d0e0f\n")
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-secoc-key", str(key))
    r.assert_outcomes(passed=1)
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider")            # no key: the STOP gets in
    r.assert_outcomes(failed=1)
    bad = pytester.path / "bad.key"
    bad.write_text("not a key\n")
    r = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", "--hil-secoc-key", str(bad))
    r.stderr.fnmatch_lines([f"*--hil-secoc-key: SecOC key file {bad}: not hexadecimal*"])
    assert r.ret == pytest.ExitCode.USAGE_ERROR
