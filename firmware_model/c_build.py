"""Build helpers for the C board (``firmware_model/c/``): native shared libraries, sanitizer runs, Cortex-M4 objects.

Reusable by anything that compiles C of this project (the C board, the PIL firmware, fuzzers).
Every build goes into a cache keyed by a SHA-256 of the compiler, its version, the flags and
the bytes of every source and of every header in the include directories, so a build happens
on first use and again only when something it depends on changed.

API
---
``SRC_DIR``
    ``firmware_model/c`` (board.c, board.h, fixedpoint.h; ``host/`` = host-side helpers).
``WARN_FLAGS``, ``NATIVE_FLAGS``, ``SANITIZE_FLAGS``, ``CROSS_FLAGS``
    The strict C99 warnings (``-std=c99 -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror``),
    the native optimisation, the sanitizers (``-fsanitize=undefined,address
    -fno-sanitize-recover=all``) and the Cortex-M4 target (``-mcpu=cortex-m4 -mthumb
    -mfloat-abi=soft -O2 -ffreestanding``).
``find_cc(cc=None) -> str``
    The host compiler: ``cc`` argument, ``$CC``, ``cc``, ``gcc``, ``clang``; raises :class:`BuildError`
    (one line, with the install command) if there is none.
``build_shared(sources, flags=(), include_dirs=(SRC_DIR,), name="lib", cc=None) -> Path``
    Compile ``sources`` (paths) with ``WARN_FLAGS + NATIVE_FLAGS + flags`` into a cached ``.so``;
    add ``SANITIZE_FLAGS`` to ``flags`` for a sanitizer build.  Returns the library path.
``cross_compile(sources, flags=(), include_dirs=(SRC_DIR,), name="obj", link=None) -> dict``
    Compile with ``arm-none-eabi-gcc`` and ``WARN_FLAGS + CROSS_FLAGS + ["-fstack-usage"] + flags``
    into cached objects; returns ``{"objects": [Path], "stack_usage": [Path], "elf": Path | None}``.
    ``link`` (a list of linker flags, e.g. ``["-nostdlib", "-Wl,-Ttext=0x8000", "-Wl,-e,board_step"]``)
    also links the objects into ``elf``.
``sanitizer_env(cc=None) -> dict``
    The environment a Python process needs to load a sanitizer ``.so``: ASan must be the first
    library of the process, so ``LD_PRELOAD`` = the compiler's ``libasan.so`` (plus ``libubsan.so``)
    and ``ASAN_OPTIONS=detect_leaks=0`` (CPython itself leaks by design at exit).
``run_sanitized(argv, env=None, cc=None, **kw) -> subprocess.CompletedProcess``
    Run ``argv`` (e.g. ``[sys.executable, "-m", "pytest", ...]``) with :func:`sanitizer_env`;
    a sanitizer finding aborts that process with a nonzero exit code and a ``runtime error`` /
    ``ERROR: AddressSanitizer`` report on stderr.  This is the robust way: loading an ASan
    library into an already running interpreter fails ("ASan runtime does not come first").
``asan_loaded() -> bool``
    True if this process has the ASan runtime mapped (i.e. it runs under :func:`run_sanitized`).
``cache_dir() -> Path``
    ``$BACKLASH_C_CACHE`` or ``~/.cache/backlash-hil/c``.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

__all__ = ["SRC_DIR", "WARN_FLAGS", "NATIVE_FLAGS", "SANITIZE_FLAGS", "CROSS_FLAGS", "ARM_GCC", "CC_INSTALL",
           "ARM_INSTALL", "BuildError", "cache_dir", "find_cc", "find_arm_gcc", "tool", "build_shared", "cross_compile",
           "sanitizer_env", "run_sanitized", "asan_loaded"]

SRC_DIR = Path(__file__).resolve().parent / "c"
WARN_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror")
NATIVE_FLAGS = ("-O2", "-fPIC", "-shared")
SANITIZE_FLAGS = ("-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")
CROSS_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2", "-ffreestanding",
               "-ffunction-sections", "-fdata-sections")
ARM_GCC = "arm-none-eabi-gcc"
CC_INSTALL = "apt-get install -y gcc libc6-dev (or set CC to a C99 compiler)"
ARM_INSTALL = "apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi"

_versions: dict[str, str] = {}


class BuildError(RuntimeError):
    """A build could not run or failed; ``str()`` is one line (the compiler output is in ``.output``)."""

    def __init__(self, msg: str, output: str = ""):
        super().__init__(msg)
        self.output = output


def cache_dir() -> Path:
    d = Path(os.environ.get("BACKLASH_C_CACHE") or Path.home() / ".cache" / "backlash-hil" / "c")
    d.mkdir(parents=True, exist_ok=True)
    return d


def find_cc(cc: str | None = None) -> str:
    """Path of the host C compiler (see module docstring); BuildError if none."""
    for cand in (cc, os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    raise BuildError(f"no C compiler found (tried $CC, cc, gcc, clang): {CC_INSTALL}")


def find_arm_gcc() -> str:
    exe = shutil.which(ARM_GCC)
    if not exe:
        raise BuildError(f"no {ARM_GCC} on PATH: {ARM_INSTALL}")
    return exe


def tool(name: str) -> str:
    """Path of a binutils tool of the cross toolchain (``objdump``, ``size``, ``nm``, ``objcopy``)."""
    exe = shutil.which(f"arm-none-eabi-{name}")
    if not exe:
        raise BuildError(f"no arm-none-eabi-{name} on PATH: {ARM_INSTALL}")
    return exe


def _version(cc: str) -> str:
    if cc not in _versions:
        r = subprocess.run([cc, "--version"], capture_output=True, text=True)
        _versions[cc] = r.stdout.splitlines()[0] if r.stdout else cc
    return _versions[cc]


def _key(cc: str, flags: Sequence[str], sources: Sequence[Path], include_dirs: Sequence[Path]) -> str:
    h = hashlib.sha256()
    h.update(f"{cc}\0{_version(cc)}\0{' '.join(flags)}\0".encode())
    files = list(sources) + sorted(p for d in include_dirs for p in Path(d).rglob("*.h"))
    for p in files:
        h.update(str(p.name).encode() + b"\0" + Path(p).read_bytes() + b"\0")
    return h.hexdigest()[:20]


def _run(argv: list[str], what: str) -> None:
    r = subprocess.run(argv, capture_output=True, text=True)
    if r.returncode != 0:
        first = next((ln for ln in r.stderr.splitlines() if "error" in ln), r.stderr.strip()[:200])
        raise BuildError(f"{what} failed: {first}", r.stderr)


def build_shared(sources: Iterable[str | Path], flags: Sequence[str] = (), include_dirs=(SRC_DIR,),
                 name: str = "lib", cc: str | None = None) -> Path:
    """Compile ``sources`` into a cached shared library; returns its path (see module docstring)."""
    cc = find_cc(cc)
    sources = [Path(s).resolve() for s in sources]
    allflags = [*WARN_FLAGS, *NATIVE_FLAGS, *flags, *(f"-I{Path(d).resolve()}" for d in include_dirs)]
    out = cache_dir() / f"{name}-{_key(cc, allflags, sources, include_dirs)}.so"
    if out.exists():
        return out
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    try:
        _run([cc, *allflags, *map(str, sources), "-o", tmp], f"{Path(cc).name} {name}")
        os.replace(tmp, out)                     # atomic: concurrent builders race harmlessly
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def cross_compile(sources: Iterable[str | Path], flags: Sequence[str] = (), include_dirs=(SRC_DIR,),
                  name: str = "obj", link: Sequence[str] | None = None) -> dict:
    """Cortex-M4 objects (and optionally a linked ELF) of ``sources``, cached; see module docstring."""
    gcc = find_arm_gcc()
    sources = [Path(s).resolve() for s in sources]
    allflags = [*WARN_FLAGS, *CROSS_FLAGS, "-fstack-usage", *flags,
                *(f"-I{Path(d).resolve()}" for d in include_dirs)]
    key = _key(gcc, allflags + list(link or ()), sources, include_dirs)
    d = cache_dir() / f"{name}-{key}"
    objs = [d / (s.stem + ".o") for s in sources]
    elf = d / f"{name}.elf" if link is not None else None
    if not (d / "done").exists():
        tmpd = Path(tempfile.mkdtemp(dir=cache_dir()))
        try:
            for s in sources:
                _run([gcc, *allflags, "-c", str(s), "-o", str(tmpd / (s.stem + ".o"))], f"{ARM_GCC} {s.name}")
            if link is not None:
                _run([gcc, *[f for f in allflags if not f.startswith("-I")], *link,
                      *(str(tmpd / (s.stem + ".o")) for s in sources), "-o", str(tmpd / f"{name}.elf")],
                     f"{ARM_GCC} link {name}")
            (tmpd / "done").write_text("ok\n")
            try:
                os.replace(tmpd, d)
            except OSError:                      # another builder won the race: theirs is identical
                shutil.rmtree(tmpd, ignore_errors=True)
        finally:
            if tmpd.exists():
                shutil.rmtree(tmpd, ignore_errors=True)
    return {"objects": objs, "stack_usage": [o.with_suffix(".su") for o in objs], "elf": elf}


def _runtime(cc: str, lib: str) -> str | None:
    r = subprocess.run([cc, f"-print-file-name={lib}"], capture_output=True, text=True)
    p = r.stdout.strip()
    return os.path.realpath(p) if p and os.path.isabs(p) and os.path.exists(p) else None


def sanitizer_env(cc: str | None = None) -> dict:
    """Environment for a child process that loads a sanitizer build (see module docstring)."""
    cc = find_cc(cc)
    asan = _runtime(cc, "libasan.so")
    if asan is None:
        raise BuildError(f"{Path(cc).name} has no libasan.so (AddressSanitizer runtime): "
                         "apt-get install -y libasan8 (or the one of your gcc)")
    pre = [asan] + [p for p in (_runtime(cc, "libubsan.so"),) if p]
    env = dict(os.environ)
    env["LD_PRELOAD"] = " ".join(pre + [p for p in env.get("LD_PRELOAD", "").split() if p not in pre])
    env["ASAN_OPTIONS"] = "detect_leaks=0:abort_on_error=0:exitcode=86"
    env["UBSAN_OPTIONS"] = "print_stacktrace=1:halt_on_error=1"
    return env


def run_sanitized(argv: Sequence[str], env: dict | None = None, cc: str | None = None,
                  **kw) -> subprocess.CompletedProcess:
    """Run ``argv`` with the sanitizer runtime preloaded; returns the completed process (text output)."""
    e = sanitizer_env(cc)
    e.update(env or {})
    kw.setdefault("capture_output", True)
    kw.setdefault("text", True)
    return subprocess.run(list(argv), env=e, **kw)


def asan_loaded() -> bool:
    try:
        return "libasan" in Path("/proc/self/maps").read_text()
    except OSError:
        return False
