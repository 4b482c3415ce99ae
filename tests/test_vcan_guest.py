"""Host side of the SocketCAN tests: boot the QEMU guest (tools/vcan-guest) and run
``pytest -m vcan tests/vcan`` inside it, with this interpreter and this checkout.

Passes only if the inner run passed AND ran a positive number of tests with none
skipped (counted from the inner JUnit XML, cross-checked with pytest's summary line on
the guest console).  Missing qemu or kernel: the ``needs("qemu-x86-vcan")`` marker skips
it with the install command on a developer's machine and fails it in CI
(``BACKLASH_HIL_REQUIRE=all`` in .ci/run), so a skipped guest run never hides that no
SocketCAN test ran.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "tools" / "vcan-guest"
GUEST_TIMEOUT_S = 900      # the guest run takes 3-4 min under TCG (measured 222 s); this only stops a hang


@pytest.mark.skipif(bool(os.environ.get("VCAN_GUEST")), reason="already inside the vcan guest")
@pytest.mark.needs("qemu-x86-vcan")
@pytest.mark.slow                     # ~4 min: in the slow set that .ci/run runs
def test_socketcan_suite_passes_inside_the_qemu_guest(tmp_path):
    result = tmp_path / "result"
    log = tmp_path / "console.log"
    cmd = [sys.executable, str(SCRIPT), "--quiet", "--timeout", str(GUEST_TIMEOUT_S),
           "--result-dir", str(result), "--log", str(log), "--cwd", str(REPO), "--",
           sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "vcan",
           "tests/vcan", "--junitxml=/vcan-guest-result/junit.xml"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=GUEST_TIMEOUT_S + 60)
    console = log.read_text(errors="replace") if log.is_file() else "(no console log)"
    tail = "\n".join(console.splitlines()[-80:])
    assert r.returncode == 0, (f"guest run failed with exit code {r.returncode}\n"
                               f"--- script stderr ---\n{r.stderr[-3000:]}\n--- console tail ---\n{tail}")
    junit = result / "junit.xml"
    assert junit.is_file(), f"the inner pytest wrote no JUnit XML\n{tail}"
    root = ET.parse(junit).getroot()
    suite = root if root.tag == "testsuite" else root.find("testsuite")
    counts = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
    assert counts["tests"] > 0, f"the guest ran no test: {counts}\n{tail}"
    assert counts["failures"] == counts["errors"] == 0, f"{counts}\n{tail}"
    assert counts["skipped"] == 0, f"tests skipped inside the guest: {counts}\n{tail}"
    m = re.search(r"^(\d+) passed\b.* in [\d.]+s", console, re.M)
    assert m and int(m.group(1)) == counts["tests"], \
        f"console summary disagrees with JUnit {counts}\n{tail}"
