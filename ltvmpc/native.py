"""Building and loading ltvmpc's native code safely: the ``riccati`` solver's C source and the functions that
``evaluation="jit"`` generates.

Both are compiled with the system's C compiler when a controller is built (never inside a control step) and
kept in a cache folder, ``$LTVMPC_CACHE`` or ``$XDG_CACHE_HOME/ltvmpc`` (default ``~/.cache/ltvmpc``).

The compiler is ``$CC``, split into words as a shell would (:func:`shlex.split`: ``CC="gcc -std=gnu99"`` or
``CC="ccache gcc"`` work; quote a path with spaces), else ``gcc`` or ``cc`` on the path. When ``$CC`` names a
program that does not exist (or cannot be split), there is no compiler (:func:`c_compiler` is None and
:func:`compiler_problem` says why): ``evaluation="jit"`` and the riccati solver's ``specialize=True`` then
raise :class:`~ltvmpc.ConfigurationError` naming ``$CC``, while the riccati solver by default uses the generic
library built at install, as with no compiler at all. A compiler that exists but fails is always an error.

A library in the cache folder runs code in the user's process when loaded, so:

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

Faults of the folder are :class:`~ltvmpc.ConfigurationError` naming it and what to do, never a raw
:class:`OSError`:

* a cache folder ltvmpc cannot write to (read-only) still serves the trusted libraries it holds; a library it
  lacks raises before the compiler runs, saying to make the folder writable or to set ``LTVMPC_CACHE``;
* a folder sitting where a library (or its hash record) belongs is removed when it is empty (it holds nothing,
  and ``rmdir`` removes nothing else), and otherwise left alone with an error naming it (it may hold the
  user's files).

A failing compiler raises :class:`~ltvmpc.ConfigurationError` with the compiler's message.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shlex
import shutil
import stat
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Sequence

from .exceptions import ConfigurationError

_LOCK = threading.Lock()


def _env_compiler() -> tuple[list[str] | None, str]:
    """``$CC`` as its words and ``""``, or ``None`` and why it is unusable (``([], "")`` when it is unset)."""
    cc = os.environ.get("CC", "")
    try:
        words = shlex.split(cc)
    except ValueError as exc:
        return None, f"CC={cc!r} cannot be split into words as a shell would ({exc})"
    if words and shutil.which(words[0]) is None:
        return None, f"CC={cc!r} names {words[0]!r}, which is not an executable program on this machine"
    return words, ""


def c_compiler() -> str | None:
    """The C compiler used for native code, as a command line: ``$CC`` when the program it names exists (with
    its arguments, see the module docstring), else, with ``CC`` unset or blank, ``gcc`` or ``cc`` on the path;
    None if there is none (:func:`compiler_problem` says why)."""
    words, _ = _env_compiler()
    if words is None:
        return None
    if words:
        return os.environ["CC"]
    return shutil.which("gcc") or shutil.which("cc")


def compiler_problem() -> str:
    """Why :func:`c_compiler` is None, with what to do (``""`` when there is a compiler)."""
    words, why = _env_compiler()
    if words is None:
        return f"{why}: set CC to an installed C compiler, or unset it to use gcc or cc"
    return "" if c_compiler() else "no C compiler found (set CC, or install gcc)"


def compiler_argv(cc: str | Sequence[str]) -> list[str]:
    """The compiler command line ``cc`` (a string as in ``$CC``, split as a shell would, or its words) as the
    words to start it with."""
    return shlex.split(cc) if isinstance(cc, str) else [str(w) for w in cc]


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
    """The compiler's ``--version`` output (first line), part of every library's cache key (``cc`` as in
    ``$CC``)."""
    try:
        res = subprocess.run([*compiler_argv(cc), "--version"], capture_output=True, text=True, timeout=30)
        return (res.stdout or res.stderr).splitlines()[0].strip() if (res.stdout or res.stderr) else cc
    except (OSError, subprocess.SubprocessError, ValueError):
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


def host_flags() -> tuple[str, ...]:
    """The opt-in flags for the host CPU (``solver_options={"specialize": "native"}`` of ``riccati``): on x86-64
    ``-march=native`` with 128-bit vectors (wider ones are slower on blocks of 2-6 numbers); elsewhere
    ``-mcpu=native``. About 15 % faster solves on an AMD EPYC (Zen 3), but the results then depend on the CPU
    (its fused multiply-add and instruction set), so the default is :func:`arch_flags`."""
    if platform.machine().lower() in ("x86_64", "amd64"):
        return ("-march=native", "-mprefer-vector-width=128")
    return ("-mcpu=native",)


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
    """Where the library of ``c_file`` built with ``flags`` by compiler ``cc`` (a command line as in ``$CC``)
    lives in the cache: its name hashes the source, the flags (the compiler's own arguments first), the
    compiler's version and the machine."""
    words = compiler_argv(cc)
    key = b"\0".join([Path(c_file).read_bytes(), " ".join([*words[1:], *flags]).encode(),
                      compiler_identity(cc).encode(), machine_identity().encode()])
    return cache_dir() / f"{stem}_{hashlib.sha256(key).hexdigest()[:16]}.so"


def build_library(c_file: Path, stem: str, flags: Sequence[str] = ("-O1",),
                  what: str = "evaluation='jit'", _retry: bool = True) -> Path:
    """Compile the C source ``c_file`` with ``flags`` into the cache (see the module docstring) and return the
    trusted library's path; a trusted cached copy is reused.

    Raises :class:`ConfigurationError` (naming ``what`` needs it) without a C compiler (saying why, e.g. a
    ``$CC`` that names no program), when the compiler fails (with its message), or when the cache folder is
    unsafe, not writable, or holds a non-empty folder where the library belongs.
    """
    cc = c_compiler()
    if not cc:
        raise ConfigurationError(f"{what} needs a C compiler: {compiler_problem()}")
    cache = secure_cache_dir()
    so = library_path(c_file, stem, flags, cc)
    if _trusted(so):
        return so
    record = so.with_name(so.name + ".sha256")
    for path in (so, record):
        _clear_folder_in_place(path, what)
    try:
        part = _write_private(cache, f".{stem}_", ".so.part")
    except OSError as exc:
        raise ConfigurationError(
            f"{what}: cannot write the library {so.name} into the native-code cache folder {cache}: "
            f"{exc.strerror or exc}; make the folder writable (chmod u+w {cache}) or set LTVMPC_CACHE to a "
            f"writable folder of your own") from None
    try:
        try:
            res = subprocess.run([*compiler_argv(cc), *flags, "-fPIC", "-shared", str(c_file), "-o", str(part),
                                  "-lm"], capture_output=True, text=True)
        except OSError as exc:
            raise ConfigurationError(f"{what}: cannot run the C compiler {cc!r}: {exc}") from None
        if res.returncode != 0:
            msg = (res.stderr or res.stdout).strip()[-2000:]
            raise ConfigurationError(f"{what}: the C compiler {cc} failed on {Path(c_file).name} (exit code "
                                     f"{res.returncode}):\n{msg}")
        try:
            os.chmod(part, 0o700)
            record_part = _write_private(cache, f".{stem}_", ".sha256.part")
            try:
                record_part.write_text(_digest(part) + "\n")
                os.chmod(record_part, 0o600)
                # the library first, then its record: a reader that sees the new record also sees the new library
                os.replace(part, so)
                os.replace(record_part, record)
            finally:
                record_part.unlink(missing_ok=True)
        except OSError as exc:
            raise ConfigurationError(f"{what}: cannot store the library {so.name} in the native-code cache folder "
                                     f"{cache}: {exc.strerror or exc}; free space there, make it writable, or set "
                                     f"LTVMPC_CACHE to another folder of your own") from None
    finally:
        part.unlink(missing_ok=True)
    if not _trusted(so):  # (another builder replaced one of the two files in between: rebuild once more)
        if _retry:
            return build_library(c_file, stem, flags, what, _retry=False)
        raise ConfigurationError(f"{what}: the library {so} changed while it was being built; try again")
    return so


def _clear_folder_in_place(path: Path, what: str) -> None:
    """Make room for the cache file ``path`` when a folder sits there: an empty one is removed (``rmdir``
    removes nothing else); one with contents raises :class:`ConfigurationError` naming it (it may hold the
    user's files, so ltvmpc leaves it alone)."""
    try:
        if not stat.S_ISDIR(os.lstat(path).st_mode):
            return
    except OSError:
        return  # (absent, or not visible: the write below reports a folder it cannot write to)
    try:
        os.rmdir(path)
    except OSError as exc:
        raise ConfigurationError(
            f"{what}: the native-code cache holds a folder {path} where ltvmpc keeps a library file, and cannot "
            f"remove it ({exc.strerror or exc}; ltvmpc removes such a folder only when it is empty); remove it "
            f"yourself (rm -r {path}) or set LTVMPC_CACHE to another folder") from None


def load_library(c_file: Path, stem: str, flags: Sequence[str], what: str) -> ctypes.CDLL:
    """:func:`build_library`, then the library loaded with :class:`ctypes.CDLL`; a cached library that fails
    to load (corrupt) is rebuilt once."""
    with _LOCK:  # (one thread builds a given library; the file protocol covers other processes)
        so = build_library(c_file, stem, flags, what)
        try:
            return ctypes.CDLL(str(so))
        except OSError:
            try:
                so.unlink(missing_ok=True)
            except OSError as exc:
                raise ConfigurationError(f"{what}: the cached library {so} does not load and cannot be removed "
                                         f"({exc.strerror or exc}); remove it, or set LTVMPC_CACHE to another "
                                         f"folder") from None
            so = build_library(c_file, stem, flags, what)
            try:
                return ctypes.CDLL(str(so))
            except OSError as exc:
                raise ConfigurationError(f"{what}: the library built from {Path(c_file).name} does not load: "
                                         f"{exc}") from None
