"""Bad flags and missing configuration end in one line and a non-zero exit, never a traceback
(issue 13 item 8, issue 14 item 5); --version, LICENSE, the -i choices."""
import argparse
import os
import re
import sys
import time
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest

from hil import argtypes as T
from hil.cli import REFUSED_INTERFACES, build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def cli(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_refusal(rc, err, needle):
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and needle in lines[0], err
    assert lines[0].startswith("backlash-hil "), err


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--out", "/etc/passwd"], "--out"),                  # was FileExistsError traceback
    (["simulate", "--out", "/etc/passwd/sub"], "--out"),              # was NotADirectoryError traceback
    (["plant", "--status-every", "0"], "--status-every"),             # was ZeroDivisionError traceback
    (["plant", "--cmd-timeout", "nan"], "--cmd-timeout"),             # was accepted; the run died later
    (["plant", "--cmd-timeout", "-1"], "--cmd-timeout"),
    (["plant", "--cmd-timeout", "1e300"], "--cmd-timeout"),           # was OverflowError (time_t) in the plant
    (["board", "--idle-timeout", "1e300"], "--idle-timeout"),
    (["bridge", "--reconnect-ms", "1e300"], "--reconnect-ms"),
    (["bridge", "--serial", "loop://", "--baud", "0"], "--baud"),     # was silently the budget's rate
    (["plant", "--secoc-key", "/nonexistent/bench.key"], "/nonexistent/bench.key"),
    (["run", "--secoc-key", "/etc/passwd"], "/etc/passwd"),           # not 32 hex digits
    (["board", "--rt-priority", "0"], "--rt-priority"),
    (["run", "--lead", "0"], "--lead"),
    (["run", "--max-miss-rate", "inf"], "--max-miss-rate"),
    (["run", "--cycles", "0"], "--cycles"),
    (["demo", "--periods", "nan"], "--periods"),
    (["simulate", "--amplitude-deg", "inf"], "--amplitude-deg"),
    (["simulate", "--decimate", "0"], "--decimate"),
    (["vectors", "--check", "/nonexistent/golden.csv"], "--check"),
    (["equiv", "--json", "/"], "--json"),
    (["faults", "--board-watchdog", "-3"], "--board-watchdog"),
    (["plant", "-i", "udp_multicast"], "udp_multicast"),               # offered, then refused, before
    (["faults", "--interface", "udp_multicast"], "--interface"),        # was a RuntimeError traceback
    (["faults", "--interface", "nonsense"], "--interface"),
])
def test_bad_flags_are_refused_in_one_line(argv, needle, capsys):
    assert_one_line_refusal(*cli(argv, capsys)[::2], needle)


def test_rt_priority_out_of_range_is_refused_up_front(capsys, tmp_path):
    """Before: the children died on sched_setscheduler and the harness waited 60 s for them."""
    t0 = time.monotonic()
    rc, _, err = cli(["run", "--rt-priority", "200", "--cycles", "50", "--out", str(tmp_path / "r")], capsys)
    assert_one_line_refusal(rc, err, "--rt-priority")
    assert time.monotonic() - t0 < 10
    assert not (tmp_path / "r").exists()


def test_bridge_on_a_nonexistent_tty_exits_nonzero(capsys):
    rc, _, err = cli(["bridge", "--serial", "/dev/ttyNOPE-backlash", "-i", "virtual", "-c", "x",
                      "--duration", "1"], capsys)                  # before: 15 failed opens, exit 0
    assert_one_line_refusal(rc, err, "/dev/ttyNOPE-backlash")


def test_pty_link_onto_an_existing_file_refuses_and_keeps_it(capsys, tmp_path):
    f = tmp_path / "precious.txt"
    f.write_text("keep me\n")
    rc, _, err = cli(["board", "--serial", "pty", "--pty-link", str(f), "--idle-timeout", "1", "--runs", "1"],
                     capsys)                                        # before: replaced, then deleted on exit
    assert_one_line_refusal(rc, err, "--pty-link")
    assert f.read_text() == "keep me\n" and not f.is_symlink()
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "nowhere")
    rc, _, err = cli(["board", "--serial", "pty", "--pty-link", str(link)], capsys)
    assert_one_line_refusal(rc, err, "--pty-link")


def test_no_bus_configuration_at_all_is_one_line(capsys, tmp_path, monkeypatch):
    for k in list(os.environ):
        if k.startswith("CAN_"):
            monkeypatch.delenv(k)
    monkeypatch.setenv("HOME", str(tmp_path))               # no ~/.canrc, ~/can.conf
    monkeypatch.chdir(tmp_path)
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf configures python-can on this machine")
    rc, _, err = cli(["board"], capsys)                      # before: CanInterfaceNotImplementedError traceback
    assert_one_line_refusal(rc, err, "no CAN interface configured")


def test_expected_errors_inside_a_command_are_one_line(capsys, monkeypatch):
    import hil.commands.vectors as vc

    def boom(args):
        raise PermissionError(13, "Permission denied", "/root/out.csv")
    monkeypatch.setattr(vc, "run", boom)                  # add_parser sets func=run when main builds the parser
    rc, _, err = cli(["vectors", "--out", "x.csv"], capsys)
    assert_one_line_refusal(rc, err, "/root/out.csv: Permission denied")


def test_a_runtime_error_caused_by_an_expected_error_is_one_line_others_are_bugs(capsys, monkeypatch):
    import hil.commands.vectors as vc

    def node_crash(args):
        try:
            raise OSError(97, "Address family not supported by protocol")
        except OSError as e:
            raise RuntimeError(f"a node crashed under faults: {e!r}") from e
    monkeypatch.setattr(vc, "run", node_crash)
    rc, _, err = cli(["vectors", "--out", "x.csv"], capsys)
    assert_one_line_refusal(rc, err, "a node crashed under faults")

    def bug(args):
        raise RuntimeError("a bug")
    monkeypatch.setattr(vc, "run", bug)
    with pytest.raises(RuntimeError, match="a bug"):
        main(["vectors", "--out", "x.csv"])


def test_version_is_the_package_version(capsys):
    rc, out, _ = cli(["--version"], capsys)
    assert rc == 0
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert out.strip() == f"backlash-hil {meta['version']}" == f"backlash-hil {version('backlash-hil')}"


def test_license_file_matches_pyproject():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Permission is hereby granted, free of charge" in text and 'THE SOFTWARE IS PROVIDED "AS IS"' in text


def test_interface_choices_are_the_accepted_ones():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    seen = 0
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.dest.endswith("interface") and a.choices:
                seen += 1
                assert not set(REFUSED_INTERFACES) & set(a.choices), name
                assert "udp_loopback" in a.choices and "virtual" in a.choices and "socketcan" in a.choices
    assert seen >= 4                                            # plant, board, run, bridge at least
    from hil.wire.transport import make_bus
    for iface in REFUSED_INTERFACES:                            # what is not offered is what make_bus refuses
        with pytest.raises(ValueError, match=iface):
            make_bus(interface=iface, channel="239.74.163.2")


# ---------------------------------------------------------------- the type functions themselves
@pytest.mark.parametrize("fn, good, bad", [
    (T.finite_float, ["0", "-1.5", "1e300"], ["nan", "inf", "-inf", "x", ""]),
    (T.positive_float, ["1e-9", "3"], ["0", "-1", "nan", "inf"]),
    (T.nonneg_float, ["0", "2"], ["-1e-9", "nan"]),
    (T.seconds, ["1e-3", "1e6"], ["0", "1e300", "1.1e6", "nan"]),
    (T.milliseconds, ["0.5", "1e9"], ["0", "1e300", "-1"]),
    (T.fraction, ["0", "1", "0.5"], ["1.01", "-0.1", "nan"]),
    (T.positive_int, ["1", "99999"], ["0", "-1", "1.5", "nan", "0x10"]),
    (T.nonneg_int, ["0"], ["-1"]),
    (T.priority, [], ["0", "100", "200", "-5", "x"]),
])
def test_type_functions(fn, good, bad):
    for g in good:
        fn(g)
    for b in bad:
        with pytest.raises(argparse.ArgumentTypeError):
            fn(b)


def test_path_type_functions(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    assert T.out_dir(str(tmp_path / "new" / "deeper")) and T.out_dir(str(tmp_path))
    for bad in (str(f), str(f / "sub")):
        with pytest.raises(argparse.ArgumentTypeError, match="is a file"):
            T.out_dir(bad)
    assert T.new_path(str(tmp_path / "free"))
    stale = tmp_path / "board-tty"                 # a killed board's link: replacing a link loses no data
    stale.symlink_to("/dev/pts/999999")
    assert T.new_path(str(stale)) == str(stale)
    with pytest.raises(argparse.ArgumentTypeError, match="exists"):
        T.new_path(str(f))
    with pytest.raises(argparse.ArgumentTypeError, match="does not exist"):
        T.new_path(str(tmp_path / "no" / "link"))
    for url in ("socket://127.0.0.1:5000", "loop://", "pty", str(f)):
        assert T.serial_port(url) == url
    with pytest.raises(argparse.ArgumentTypeError, match="no such serial port"):
        T.serial_port(str(tmp_path / "ttyX"))
    assert T.out_file(str(tmp_path / "o.csv"))
    with pytest.raises(argparse.ArgumentTypeError, match="is a folder"):
        T.out_file(str(tmp_path))
    with pytest.raises(argparse.ArgumentTypeError, match="not found"):
        T.in_file(str(tmp_path / "nope"))


# ---------------------------------------------------------------- progress bar ETA (issue 14 item 5)
def _eta_seconds(text):
    m = re.findall(r"<((?:\d+:)?\d+:\d+)", text)
    if not m:
        return None
    parts = [int(x) for x in m[-1].split(":")]
    return sum(v * 60 ** i for i, v in enumerate(reversed(parts)))


def test_first_progress_update_shows_no_absurd_eta(capsys, monkeypatch):
    """Before: the bar's clock started before the nodes, so 1 cycle after 1 s showed 52:05:03 to go."""
    from hil.commands.run import progress_bar
    monkeypatch.setattr(sys, "stderr", sys.stderr)
    bar, progress = progress_bar("run")
    time.sleep(1.2)                                # start-up: nodes booting, no cycle done yet
    progress(1, 125_664)
    bar.refresh()
    first = capsys.readouterr().err.split("\r")[-1]
    eta = _eta_seconds(first)
    assert eta is None or eta < 3600, first
    time.sleep(0.3)
    progress(3000, 125_664)                        # ~10,000 cycles/s from here on
    bar.refresh()
    later = capsys.readouterr().err.split("\r")[-1]
    bar.close()
    eta = _eta_seconds(later)
    assert eta is not None and eta < 120, later


# ---------------------------------------------------------------- run names its channel (issue 14 item 5)
def test_run_help_and_first_output_line_name_the_channel(tmp_path, capsys):
    import subprocess
    rc, out, _ = cli(["run", "--help"], capsys)
    assert rc == 0 and "40000..60000" in " ".join(out.split()) and "first output line names" in " ".join(out.split())
    p = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--cycles", "100", "--no-record",
                        "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    first = p.stdout.splitlines()[0]
    m = re.fullmatch(r"run: plant and board processes on udp_loopback channel 127\.0\.0\.1:(\d+)(\+\d+)?", first)
    assert m and 40000 <= int(m.group(1)) < 60000, first


def test_rt_priority_this_process_may_not_use_is_refused_up_front(tmp_path):
    """Before: in range but without CAP_SYS_NICE, both children died and run waited 60 s for them."""
    import shutil
    import subprocess
    if T.rt_priority_refusal(20) is None:
        assert T.priority("20") == 20 and T.priority("99") == 99
    else:
        with pytest.raises(argparse.ArgumentTypeError, match="not allowed here"):
            T.priority("20")
    if os.geteuid() != 0 or not shutil.which("setpriv"):
        pytest.skip("needs root and util-linux setpriv to drop CAP_SYS_NICE")
    t0 = time.monotonic()
    p = subprocess.run(["setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", sys.executable, "-m",
                        "hil.cli", "run", "--rt-priority", "20", "--cycles", "100", "--no-record",
                        "--out", str(tmp_path / "r")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and time.monotonic() - t0 < 30, (p.returncode, p.stderr)
    assert p.stderr.strip().count("\n") == 0 and "--rt-priority" in p.stderr and "CAP_SYS_NICE" in p.stderr


def test_no_flag_of_any_command_accepts_nan_or_inf():
    """Every float flag goes through hil.argtypes (a raw type=float takes 'nan' and 'inf')."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    probed = 0
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.type is float:
                pytest.fail(f"{name} {a.option_strings[0]}: type=float accepts nan/inf; use hil.argtypes")
            if a.type is None or not a.option_strings or a.nargs == 0:
                continue
            for bad in ("nan", "inf", "-inf"):
                try:
                    v = a.type(bad)
                except (argparse.ArgumentTypeError, ValueError, TypeError):
                    continue
                assert not (isinstance(v, float) and v != v or v in (float("inf"), float("-inf"))), \
                    (name, a.option_strings, bad)
            probed += 1
    assert probed > 40
