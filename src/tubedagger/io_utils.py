"""Safe file output: write to a temporary sibling, then rename into place.

An interrupted write therefore never leaves a half-written file or directory
under the final name, and nothing existing is replaced unless asked.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def refuse_existing(path: str | os.PathLike, *, overwrite: bool) -> None:
    """Raise FileExistsError when `path` exists and overwriting was not asked for."""
    if Path(path).exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass --overwrite (overwrite=True) to replace it")


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, overwrite: bool = True) -> Iterator[str]:
    """Yield a temporary file path; on success it is renamed to `path`."""
    path = Path(path)
    refuse_existing(path, overwrite=overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary directory; on success it replaces `path`.

    An existing `path` is kept until the new directory is complete, and is
    only replaced when `overwrite` is set.
    """
    path = Path(path)
    refuse_existing(path, overwrite=overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; give the usual permissions
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


PACKAGE_VERSION_KEY = "package_version"
"""The one metadata key under which every file records the tubedagger version that wrote it."""


def file_header(format_name: str, version: int) -> dict:
    """The header every tubedagger file starts its metadata with: format, format_version, package_version."""
    from tubedagger import __version__

    return {"format": format_name, "format_version": version, PACKAGE_VERSION_KEY: __version__}


def check_file_header(meta, *, where: str | os.PathLike, format_name: str, versions, error: type[Exception]) -> int:
    """Raise `error` unless `meta` is a dict with this format and a readable format_version; return that version.

    `where` names the file in the message; `versions` are the format versions this code reads.
    """
    if not isinstance(meta, dict) or meta.get("format") != format_name:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise error(f"{where} is not a {format_name} file (format {found!r})")
    version = meta.get("format_version")
    if version not in tuple(versions):
        written_by = meta.get(PACKAGE_VERSION_KEY)
        by = f" (written by tubedagger {written_by})" if written_by else ""
        raise error(f"{where} has format_version {version!r}{by}; this tubedagger reads "
                    f"{', '.join(map(str, versions))}")
    return version
