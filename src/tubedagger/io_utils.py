"""Safe file output: write to a temporary sibling, flush it to disk, then rename into place.

An interrupted write (or a power cut) therefore never leaves a half-written
file or directory under the final name, and nothing existing is replaced
unless asked. `check_output` refuses a bad output location (exists, a folder
where a file belongs, a missing or unwritable parent) before any work.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import glob
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator, Literal


def umask() -> int:
    """The process's umask (read without changing it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


STAGING_SUFFIXES = (".tmp", ".new")
"""Suffixes of the hidden siblings `.<name>.<pid>.<random><suffix>` in which outputs are built before their rename."""


def staging_prefix(path: Path) -> str:
    """The prefix of a hidden staging sibling of `path`: `.<name>.<pid>.`, so that a later run can tell whether
    the process that made it is gone (`clear_debris`)."""
    return f".{path.name}.{os.getpid()}."


_own_staging: set[str] = set()
"""This process's staging siblings not yet renamed into place or removed (`new_staging`, `staging_done`)."""


def new_staging(path: Path, suffix: str, *, folder: bool) -> Path:
    """Make an empty hidden staging sibling of `path` (`.<name>.<pid>.<random><suffix>`, a folder or a file) with
    the usual permissions, and remember it until `staging_done`, so that an early exit removes it
    (`remove_own_staging`)."""
    prefix = staging_prefix(path)
    if folder:
        made = tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=path.parent)
        os.chmod(made, 0o777 & ~umask())  # mkdtemp makes 0700
    else:
        fd, made = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=path.parent)
        os.close(fd)
        os.chmod(made, 0o666 & ~umask())  # mkstemp makes 0600
    _own_staging.add(made)
    return Path(made)


def staging_done(staging: str | os.PathLike) -> None:
    """Forget a staging sibling of `new_staging`: it was renamed into place, or removed."""
    _own_staging.discard(os.fspath(staging))


def remove_own_staging() -> None:
    """Remove this process's staging siblings that are still there, for an exit that skips their `finally`
    blocks: Ctrl-C's grace period ran out while a compile held the main thread (`cli._watch_interrupts`).
    One already renamed into place is no longer under its staging name and is not touched."""
    for staged in _own_staging.copy():  # set.copy is one step under the GIL: the main thread may add meanwhile
        with contextlib.suppress(OSError):
            shutil.rmtree(staged) if os.path.isdir(staged) and not os.path.islink(staged) else os.remove(staged)
        staging_done(staged)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def clear_debris(path: str | os.PathLike) -> list[Path]:
    """Remove the staging siblings of `path` that a killed run left (their process is gone); return them.

    Each removal is said in one line on stderr. A staging sibling of a process running on this machine is left
    alone (a folder that several machines write the same output into at once is not supported), and so
    is `.<name>.*.old`, which holds an earlier output that an interruption kept from being replaced (its line
    says where it is and that it is yours to keep or delete).
    """
    import re
    import sys

    path = Path(path)
    if not path.parent.is_dir():
        return []
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(\d+)\.[^.]+({'|'.join(map(re.escape, STAGING_SUFFIXES))})$")
    removed = []
    for sibling in sorted(path.parent.glob(f".{glob.escape(path.name)}.*")):
        found = pattern.match(sibling.name)
        if found and int(found.group(1)) != os.getpid() and not _alive(int(found.group(1))):
            try:
                shutil.rmtree(sibling) if sibling.is_dir() and not sibling.is_symlink() else sibling.unlink()
            except OSError:
                continue
            removed.append(sibling)
            print(f"tubedagger: removed {sibling}, left half-written by an interrupted run (process "
                  f"{found.group(1)})", file=sys.stderr)
        elif sibling.name.endswith(".old") and sibling.is_dir():
            print(f"tubedagger: note: {sibling} holds an earlier {path.name} that an interrupted replace kept; "
                  "delete it once you no longer need it", file=sys.stderr)
    return removed


def one_line(error: BaseException) -> str:
    """An exception's message on one line (pyarrow's and yaml's span several)."""
    return " ".join(str(error).split()) or type(error).__name__


def read_npz(path: str | os.PathLike, *, error: type[Exception], what: str) -> dict:
    """Every array of the .npz file at `path` ({name: ndarray}), never unpickling anything.

    `error` (the reader's own ValueError class) with a one-line message naming `path` and `what` it should
    be, for a file that is missing, cut short or otherwise not a zip of .npy arrays, a single .npy array,
    an object array, or an array whose header declares more memory than this machine can give.
    """
    import zipfile
    import zlib

    import numpy as np

    path = Path(path)
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise error(f"{path} is a single .npy array, not a {what}")
        with loaded:
            return {name: loaded[name] for name in loaded.files}
    except error:
        raise
    except MemoryError as failure:  # a header that declares a huge shape: refused, never half-allocated
        raise error(f"cannot read {path} as a {what}: an array declares more memory than there is "
                    f"({one_line(failure)})") from None
    # BadZipFile: cut short; zlib.error: a compressed member's bytes damaged (np.savez_compressed files)
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as failure:
        raise error(f"cannot read {path} as a {what}: {one_line(failure)}") from None


class OperationFailed(RuntimeError):
    """An operation that failed for a reason other than bad input (a Ray group whose worker kept dying), with a
    one-line message that says what is kept and what to do: the CLI prints it and exits 1."""


class MissingParentError(ValueError):
    """An output path whose folder does not exist (a typo must not build a new tree)."""


def refuse_existing(path: str | os.PathLike, *, overwrite: bool) -> None:
    """Raise FileExistsError when `path` exists and overwriting was not asked for."""
    if Path(path).exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass --overwrite to replace it")


def _first_missing(folder: Path) -> Path | None:
    """The outermost missing folder on the way to `folder` (None when it exists)."""
    missing = None
    for candidate in (folder, *folder.parents):
        if candidate.exists():
            break
        missing = candidate
    return missing


def check_output(path: str | os.PathLike, *, kind: Literal["file", "folder"], overwrite: bool = False,
                 parents: bool = False, what: str = "output") -> Path:
    """Refuse a bad output location before any work is done; return `path` as a Path.

    - it exists and `overwrite` is not set: FileExistsError;
    - it is a folder where a file belongs, or a file where a folder belongs: ValueError;
    - its parent folder is missing and `parents` is not set (MissingParentError, naming the missing
      folder), or a file stands where a parent folder belongs: ValueError;
    - the nearest existing folder is not writable: PermissionError (an OSError naming it).

    `what` names the location in messages (e.g. "--out").
    """
    path = Path(path)
    if kind == "file" and path.is_dir():
        raise ValueError(f"{what} {path} is a folder; give a file path")
    if kind == "folder" and path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} is a file, not a folder")
    refuse_existing(path, overwrite=overwrite)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{what} {path}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise PermissionError(errno.EACCES, "folder is not writable", str(parent))
            break
    missing = _first_missing(path.parent)
    if missing is not None and not parents:
        raise MissingParentError(f"{what} {path}: folder {missing} does not exist; create it first "
                                 f"(mkdir -p {path.parent})")
    return path


def _prepare_parent(path: Path, parents: bool) -> None:
    if path.parent.is_dir():
        return
    if not parents:
        check_output(path, kind="file", overwrite=True)  # raises, naming what is missing or in the way
    path.parent.mkdir(parents=True, exist_ok=True)


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file's or a folder's contents (its entries) to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as error:  # some filesystems cannot fsync a folder; the data itself was flushed
        if error.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def fsync_tree(root: str | os.PathLike) -> None:
    """fsync every file and folder under `root` (and `root`)."""
    for folder, _, files in os.walk(root):
        for name in files:
            fsync_path(os.path.join(folder, name))
        fsync_path(folder)


@contextlib.contextmanager
def _naming(path: Path) -> Iterator[None]:
    """An OSError without a file name (a write that hit a full disk: "No space left on device", "File too
    large") gets `path`, so that the one-line error says which output failed."""
    try:
        yield
    except OSError as error:
        if error.filename is None and error.errno is not None:
            raise OSError(error.errno, error.strerror or str(error), str(path)) from error
        raise


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, overwrite: bool = True, parents: bool = True) -> Iterator[str]:
    """Yield a temporary file path; on success it is flushed to disk (fsync) and renamed to `path`.

    A missing parent folder is created only with `parents` (the default, for
    files inside folders the caller owns, e.g. a run folder's `tubes/`);
    `parents=False` raises MissingParentError naming it. A user-given output
    location should be checked with `check_output` before any work.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder; give a file path")
    refuse_existing(path, overwrite=overwrite)
    _prepare_parent(path, parents)
    clear_debris(path)
    tmp = os.fspath(new_staging(path, ".tmp", folder=False))
    try:
        with _naming(path):
            yield tmp
            fsync_path(tmp)
        if overwrite:
            os.replace(tmp, path)
        else:
            _link_no_clobber(tmp, path)
        fsync_path(path.parent)  # the rename itself
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
        staging_done(tmp)


def _link_no_clobber(tmp: str, path: Path) -> None:
    """Put `tmp` at `path` unless something is there by now (a hard link fails atomically if so)."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise FileExistsError(f"{path} already exists; pass --overwrite to replace it") from None
    except OSError:  # a filesystem without hard links: check, then rename
        refuse_existing(path, overwrite=False)
        os.replace(tmp, path)
    else:
        os.remove(tmp)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def exchange_paths(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Swap two existing paths in one atomic step (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # an old kernel or a filesystem without it
    raise OSError(code, os.strerror(code), str(b))


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, *, overwrite: bool = False, parents: bool = True) -> Iterator[Path]:
    """Yield a temporary directory; on success it is flushed to disk and replaces `path`.

    An existing `path` is kept until the new directory is complete, and is
    only replaced when `overwrite` is set. The replacement is one atomic swap
    (renameat2 RENAME_EXCHANGE) where the OS offers it, so `path` always names
    either the old or the new directory; elsewhere the old one is first
    renamed to a hidden sibling `.<name>.<random>.old` and the new one renamed
    into place right after (two renames: between them `path` does not exist,
    and an interruption there leaves the old directory under that sibling
    name, never deleted). `parents` as in `atomic_output`.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path} is a file, not a folder")
    refuse_existing(path, overwrite=overwrite)
    _prepare_parent(path, parents)
    clear_debris(path)
    tmp = new_staging(path, ".tmp", folder=True)
    try:
        with _naming(path):
            yield tmp
            fsync_tree(tmp)
        if path.exists():
            if not overwrite:
                refuse_existing(path, overwrite=False)
            if exchange_paths(tmp, path):
                fsync_path(path.parent)
                shutil.rmtree(tmp)  # now the old directory
            else:
                old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
                os.replace(path, old / path.name)
                try:
                    os.replace(tmp, path)
                except BaseException:
                    os.replace(old / path.name, path)  # put the old one back
                    raise
                fsync_path(path.parent)
                shutil.rmtree(old)
        else:
            os.replace(tmp, path)
            fsync_path(path.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
        staging_done(tmp)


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
