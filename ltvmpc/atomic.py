"""Atomic file output: write to a temporary file in the target's folder, then rename it into place.

Every file the CLI and the benchmarks write (PNG, CSV, JSON, Markdown) goes through :func:`atomic_write`.
An interrupted write (Ctrl-C, a full disk, a crash in the code producing the content) therefore leaves
either the previous file, untouched, or the complete new one, never a truncated file; the temporary file
is removed. The rename is :func:`os.replace`, atomic on POSIX and Windows when both names are in the same
folder, which is why the temporary file is created next to the target.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Iterator

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: prefix of the temporary files (hidden on POSIX): ``.<target name>.<random hex>.tmp``
TEMP_PREFIX = "."
TEMP_SUFFIX = ".tmp"


def _create_temp(path: Path) -> tuple[int, Path]:
    """Create a new, empty temporary file next to ``path``; returns its descriptor and path.

    ``os.open`` with mode 0o666 lets the process umask set the permissions, as a plain ``open(path, "w")``
    would (``tempfile.mkstemp`` would make every output 0o600). ``O_EXCL`` never reuses an existing file.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = path.with_name(f"{TEMP_PREFIX}{path.name}.{secrets.token_hex(4)}{TEMP_SUFFIX}")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"could not create a temporary file next to {path}")


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **open_kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` for writing; on a clean exit of the ``with`` block, flush it
    to disk and rename it to ``path`` (replacing any previous file), else delete it and re-raise.

    ``mode`` is ``"w"`` (text; ``open_kwargs`` such as ``newline=""`` or ``encoding`` go to :func:`open`)
    or ``"wb"`` (binary). The folder of ``path`` is created if missing. Yields the open file object.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(target)
    try:
        if mode == "w":
            open_kwargs.setdefault("encoding", "utf-8")
        with os.fdopen(fd, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:  # KeyboardInterrupt included: the previous file stays, the temporary one goes
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write`); returns the path."""
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return Path(path)


def figure_format(path: str | os.PathLike[str]) -> str:
    """The matplotlib output format of ``path``: its extension (lower case, without the dot), or
    matplotlib's default ``savefig.format`` (``png``) when it has none. Does not check that matplotlib
    supports it (see :func:`supported_figure_formats`)."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix:
        return suffix
    import matplotlib
    return str(matplotlib.rcParams["savefig.format"])


def supported_figure_formats() -> dict[str, str]:
    """Extension -> description of the file formats matplotlib can write (``png``, ``pdf``, ``svg``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase
    return dict(FigureCanvasBase.get_supported_filetypes())


def save_figure(fig: "Figure", path: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """``fig.savefig`` to ``path`` atomically, in the format its extension names (see
    :func:`figure_format`); ``savefig_kwargs`` (``dpi``, ...) go to :meth:`~matplotlib.figure.Figure.savefig`.
    Returns the path."""
    fmt = savefig_kwargs.pop("format", None) or figure_format(path)
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format=fmt, **savefig_kwargs)
    return Path(path)
