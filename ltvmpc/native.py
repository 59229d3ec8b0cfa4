"""Building and loading ltvmpc's native code safely: the ``riccati`` solver's C source and the functions that
``evaluation="jit"`` generates.

Both are compiled with the system's C compiler (``$CC``, else ``gcc`` or ``cc``) when a controller is built
(never inside a control step) and kept in a cache folder, ``$LTVMPC_CACHE`` or
``$XDG_CACHE_HOME/ltvmpc`` (default ``~/.cache/ltvmpc``). A library in that folder runs code in the user's
process when loaded, so:

* the folder is created with mode 0700, and refused (:class:`~ltvmpc.ConfigurationError`, naming it) when it
  is not a real folder owned by the user or when group or others may write to it;
* a library's name is a hash of its source, the compiler flags, the compiler's version and the machine
  (architecture, operating system, C library, host name), so that a cache shared between machines or
  compilers never hands one the other's library;
* a library is compiled into a private temporary file (``mkstemp``) and renamed into place atomically, next
  to a record of its SHA-256; two threads or processes building the same library at once each get a
  complete one;
* before loading, the file must be a regular file owned by the user, not writable by others, and match its
  recorded hash; a file that fails (corrupt, truncated, or not built by ltvmpc) is rebuilt, not loaded.

A failing compiler raises :class:`~ltvmpc.ConfigurationError` with the compiler's message.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Sequence

from .exceptions import ConfigurationError

_LOCK = threading.Lock()


def c_compiler() -> str | None:
    """The C compiler used for native code: ``$CC``, else ``gcc`` or ``cc`` on the path (None if none)."""
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def cache_dir() -> Path:
    """The cache folder: ``$LTVMPC_CACHE``, else ``$XDG_CACHE_HOME/ltvmpc``, else ``~/.cache/ltvmpc``."""
    env = os.environ.get("LTVMPC_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ltvmpc"


def secure_cache_dir() -> Path:
    """:func:`cache_dir`, created with mode 0700 if missing; raises :class:`ConfigurationError` when it is
    not a folder owned by this user, or is writable by group or others (anyone who can write there could
    plant a library that ltvmpc would load)."""
    d = cache_dir()
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(d)
    except OSError as exc:
        raise ConfigurationError(f"cannot create the native-code cache folder {d}: {exc.strerror or exc} "
                                 "(set LTVMPC_CACHE to a folder of your own)") from None
    if not stat.S_ISDIR(st.st_mode):
        raise ConfigurationError(f"the native-code cache {d} is not a folder (a symbolic link or a file); "
                                 "set LTVMPC_CACHE to a folder of your own")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise ConfigurationError(f"refusing the native-code cache {d}: it is owned by another user (uid "
                                 f"{st.st_uid}); set LTVMPC_CACHE to a folder of your own")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ConfigurationError(f"refusing the native-code cache {d}: group or others may write to it (mode "
                                 f"{stat.S_IMODE(st.st_mode):o}), so anyone with that access could plant code "
                                 f"that ltvmpc loads; run chmod 700 {d} or set LTVMPC_CACHE to another folder")
    return d


@functools.lru_cache(maxsize=None)
def compiler_identity(cc: str) -> str:
    """The compiler's ``--version`` output (first line), part of every library's cache key."""
    try:
        res = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return (res.stdout or res.stderr).splitlines()[0].strip() if (res.stdout or res.stderr) else cc
    except (OSError, subprocess.SubprocessError):
        return cc


@functools.lru_cache(maxsize=None)
def cpu_identity() -> str:
    """The CPU's model and instruction-set flags (Linux: ``/proc/cpuinfo``; elsewhere what :mod:`platform`
    knows): part of every library's cache key, so a cache folder shared between machines keeps one library per
    CPU."""
    try:
        with open("/proc/cpuinfo") as fh:
            keep = {}
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "flags", "Features", "CPU part") and key not in keep:
                    keep[key] = value.strip()
            if keep:
                return "|".join(f"{k}={v}" for k, v in sorted(keep.items()))
    except OSError:
        pass
    return platform.processor()


def arch_flags() -> tuple[str, ...]:
    """Code-generation flags of the solver library specialised to a controller's stage sizes: the same
    instructions on every CPU of an architecture, so that results do not depend on the host.

    No ``-march=native``: it lets the compiler use the host's fused multiply-add and vector width, which round
    differently (an interior point's iterates, and so which steps converge, then differ between an AMD and an
    Intel machine, or with and without AVX-512). ``-ffp-contract=off`` keeps ``a * b + c`` two roundings also
    where the architecture's baseline has a fused multiply-add (aarch64), as ISO C specifies."""
    return ("-ffp-contract=off",)


def machine_identity() -> str:
    """Architecture, operating system, C library, host name and CPU (:func:`cpu_identity`): libraries are never
    shared across them."""
    libc = " ".join(platform.libc_ver())
    return f"{platform.machine()}|{platform.system()} {platform.release()}|{libc}|{platform.node()}|{cpu_identity()}"


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _trusted(so: Path) -> bool:
    """True when ``so`` is a regular file of this user, not writable by others, matching its recorded hash."""
    record = so.with_name(so.name + ".sha256")
    try:
        st = os.lstat(so)
        rst = os.lstat(record)
    except OSError:
        return False
    for s in (st, rst):
        if not stat.S_ISREG(s.st_mode) or s.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            return False
        if hasattr(os, "getuid") and s.st_uid != os.getuid():
            return False
    try:
        return record.read_text().strip() == _digest(so)
    except OSError:
        return False


def _write_private(folder: Path, prefix: str, suffix: str) -> Path:
    fd, name = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=suffix)
    os.close(fd)
    return Path(name)


def library_path(c_file: Path, stem: str, flags: Sequence[str], cc: str) -> Path:
    """Where the library of ``c_file`` built with ``flags`` by compiler ``cc`` lives in the cache: its name
    hashes the source, the flags, the compiler's version and the machine."""
    key = b"\0".join([Path(c_file).read_bytes(), " ".join(flags).encode(), compiler_identity(cc).encode(),
                      machine_identity().encode()])
    return cache_dir() / f"{stem}_{hashlib.sha256(key).hexdigest()[:16]}.so"


def build_library(c_file: Path, stem: str, flags: Sequence[str] = ("-O1",),
                  what: str = "evaluation='jit'", _retry: bool = True) -> Path:
    """Compile the C source ``c_file`` with ``flags`` into the cache (see the module docstring) and return the
    trusted library's path; a trusted cached copy is reused.

    Raises :class:`ConfigurationError` (naming ``what`` needs it) without a C compiler, when the compiler
    fails (with its message), or when the cache folder is unsafe.
    """
    cc = c_compiler()
    if not cc:
        raise ConfigurationError(f"{what} needs a C compiler (set CC, or install gcc)")
    cache = secure_cache_dir()
    so = library_path(c_file, stem, flags, cc)
    if _trusted(so):
        return so
    part = _write_private(cache, f".{stem}_", ".so.part")
    try:
        res = subprocess.run([cc, *flags, "-fPIC", "-shared", str(c_file), "-o", str(part), "-lm"],
                             capture_output=True, text=True)
        if res.returncode != 0:
            msg = (res.stderr or res.stdout).strip()[-2000:]
            raise ConfigurationError(f"{what}: the C compiler {cc} failed on {Path(c_file).name} (exit code "
                                     f"{res.returncode}):\n{msg}")
        os.chmod(part, 0o700)
        record = _write_private(cache, f".{stem}_", ".sha256.part")
        record.write_text(_digest(part) + "\n")
        os.chmod(record, 0o600)
        # the library first, then its record: a reader that sees the new record also sees the new library
        os.replace(part, so)
        os.replace(record, so.with_name(so.name + ".sha256"))
    finally:
        part.unlink(missing_ok=True)
    if not _trusted(so):  # (another builder replaced one of the two files in between: rebuild once more)
        if _retry:
            return build_library(c_file, stem, flags, what, _retry=False)
        raise ConfigurationError(f"{what}: the library {so} changed while it was being built; try again")
    return so


def load_library(c_file: Path, stem: str, flags: Sequence[str], what: str) -> ctypes.CDLL:
    """:func:`build_library`, then the library loaded with :class:`ctypes.CDLL`; a cached library that fails
    to load (corrupt) is rebuilt once."""
    with _LOCK:  # (one thread builds a given library; the file protocol covers other processes)
        so = build_library(c_file, stem, flags, what)
        try:
            return ctypes.CDLL(str(so))
        except OSError:
            so.unlink(missing_ok=True)
            so = build_library(c_file, stem, flags, what)
            try:
                return ctypes.CDLL(str(so))
            except OSError as exc:
                raise ConfigurationError(f"{what}: the library built from {Path(c_file).name} does not load: "
                                         f"{exc}") from None
