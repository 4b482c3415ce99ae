"""System requirements that pip cannot install: one registry, used by the tests and the CLI.

Each :class:`Requirement` names what it is for, how to detect it on this machine and the
Debian packages that provide it.  The test suite marks a test that needs one with
``@pytest.mark.needs("NAME")``: where the requirement is missing the test is skipped with the
install command, and the end of the run prints one block listing what was skipped and the
single command that installs all of it.  With ``BACKLASH_HIL_REQUIRE=all`` (or a comma list
of names) such a test fails instead; ``.ci/run`` sets it, so CI never skips silently.
Commands that need a requirement (``pil``, the native C build) call :func:`missing` and
print :func:`install_hint` in their one-line error.
"""
from __future__ import annotations

import glob
import os
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Requirement", "REQUIREMENTS", "REQUIRE_ENV", "missing", "install_command", "install_hint",
           "required_names"]

#: environment variable that turns skips into failures: ``all`` or ``name1,name2``
REQUIRE_ENV = "BACKLASH_HIL_REQUIRE"


@dataclass(frozen=True)
class Requirement:
    """A system requirement: ``detect()`` returns what is missing (empty list: present)."""
    name: str
    purpose: str
    apt: tuple[str, ...]
    detect: Callable[[], list[str]]


def _which(*exes: str) -> Callable[[], list[str]]:
    def detect() -> list[str]:
        return [f"`{e}` not on PATH" for e in exes if not shutil.which(e)]
    return detect


def _detect_vcan_guest() -> list[str]:
    out = _which("qemu-system-x86_64")()
    if not any(Path(p).is_file() for p in ("/bin/busybox", "/usr/bin/busybox")):
        out.append("no static busybox")
    if not any(Path(f"/lib/modules/{Path(k).name[8:]}/modules.dep").is_file()
               for k in glob.glob("/boot/vmlinuz-*")):
        out.append("no kernel with modules in /boot")
    return out


def _detect_arm_gcc() -> list[str]:
    out = _which("arm-none-eabi-gcc", "arm-none-eabi-objdump", "arm-none-eabi-size")()
    newlib = glob.glob("/usr/lib/arm-none-eabi/newlib/thumb/v7e-m/nofp/libc.a") + \
        glob.glob("/usr/lib/arm-none-eabi/lib/thumb/v7e-m/nofp/libc.a")
    if not newlib:
        out.append("no newlib for thumb/v7e-m (libnewlib-arm-none-eabi)")
    return out


def _detect_cc() -> list[str]:
    return [] if (shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")) else ["no C compiler (cc/gcc)"]


REQUIREMENTS: dict[str, Requirement] = {r.name: r for r in (
    Requirement("qemu-x86-vcan", "the SocketCAN tests in a QEMU guest (tools/vcan-guest)",
                ("qemu-system-x86", "linux-image-amd64", "busybox-static", "can-utils"), _detect_vcan_guest),
    Requirement("cc", "the native build of the C board (firmware_model/c)", ("gcc", "libc6-dev"), _detect_cc),
    Requirement("arm-gcc", "the Cortex-M4 cross build of the C board and the PIL firmware",
                ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi"), _detect_arm_gcc),
    Requirement("qemu-arm", "the emulated Cortex-M4 (mps2-an386) of the PIL bench",
                ("qemu-system-arm",), _which("qemu-system-arm")),
)}


def _get(name: str) -> Requirement:
    try:
        return REQUIREMENTS[name]
    except KeyError:
        raise ValueError(f"unknown system requirement {name!r} (known: {', '.join(REQUIREMENTS)})") from None


def missing(name: str) -> list[str]:
    """What is missing for requirement ``name`` on this machine (empty: it is present)."""
    return _get(name).detect()


def install_command(names: Iterable[str]) -> str:
    """The one apt command that installs every requirement in ``names``."""
    pkgs: list[str] = []
    for n in names:
        pkgs += [p for p in _get(n).apt if p not in pkgs]
    return ("sudo apt-get update && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y "
            "--no-install-recommends " + " ".join(pkgs))


def install_hint(name: str) -> str:
    """One line: what requirement ``name`` is for, what is missing, and how to install it."""
    r = _get(name)
    return f"needs {r.name} ({r.purpose}): {'; '.join(r.detect()) or 'present'}; install: {install_command([name])}"


def required_names(env: dict[str, str] | None = None) -> set[str]:
    """The requirements that must be present (``BACKLASH_HIL_REQUIRE``): ``all`` or a comma list."""
    raw = (env if env is not None else os.environ).get(REQUIRE_ENV, "").strip()
    if not raw:
        return set()
    if raw == "all":
        return set(REQUIREMENTS)
    names = {n.strip() for n in raw.split(",") if n.strip()}
    for n in names:
        _get(n)
    return names
