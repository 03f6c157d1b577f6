"""Atomic file output: write to a hidden temporary file, then rename it onto the target.

A file is written under a temporary name in the target's own folder (same file system, so the final
:func:`os.replace` is atomic) and renamed onto the target only when the writer finished cleanly. A crash or an
exception leaves the target as it was (missing, or the previous version untouched) and, through
:meth:`AtomicOutputFile.discard`, no temporary file behind.

A process killed outright (SIGKILL, a power cut) cannot delete its temporary file. Its name says whose it is
(``.clip.tmp-<pid>-<host>-<random>.mp4``), so the next :class:`AtomicOutputFile` for the same target removes
it once that process is gone (:func:`remove_stale_temporaries`).
"""

import contextlib
import errno
import hashlib
import json
import os
import re
import secrets
import socket
import time
from typing import Iterator, List, NoReturn, Union

from stn_stab.io.errors import OutputExistsError, OutputPathError, OutputWriteError
from stn_stab.io.paths import check_overwrite

__all__ = ["AtomicOutputFile", "remove_stale_temporaries", "temporary_name", "write_json_atomically"]

PathLike = Union[str, "os.PathLike[str]"]

#: temporary files of the naming before the owner's pid was part of it are removed after this long untouched
LEGACY_STALE_AFTER_S = 24 * 3600


def _host_tag() -> str:
    """8 hex digits of this machine's name: a pid says whether its process lives only on the machine that wrote
    it (a folder may be shared over the network)."""
    return hashlib.sha1(socket.gethostname().encode("utf-8", "replace")).hexdigest()[:8]


def temporary_name(target: PathLike, token: str) -> str:
    """Path of the hidden temporary file used to write ``target``.

    The temporary file lies in the target's folder and keeps its extension (FFmpeg picks the container
    format from it): ``out/clip.mp4`` -> ``out/.clip.tmp-<token>.mp4``.

    Args:
        target: final path of the file.
        token: text that makes the name unique (:class:`AtomicOutputFile`: ``<pid>-<host>-<random>``).

    Returns:
        The temporary path.
    """
    folder, name = os.path.split(os.path.abspath(os.fspath(target)))
    stem, ext = os.path.splitext(name)
    return os.path.join(folder, f".{stem}.tmp-{token}{ext}")


def _process_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    except OSError:
        return True
    return True


def remove_stale_temporaries(target: PathLike) -> List[str]:
    """Delete the temporary files that earlier writers of ``target`` left behind when they were killed.

    A temporary file of ``target`` (:func:`temporary_name`) is stale when the process named in it no longer runs
    on this machine; one of another machine is left alone (its process cannot be checked from here), and so is
    one whose process still runs. A file of the older naming without a pid is stale once untouched for
    :data:`LEGACY_STALE_AFTER_S`. Errors (a file removed meanwhile, no permission) are ignored: this is tidying.

    Args:
        target: final path of a file about to be written.

    Returns:
        The paths removed.
    """
    folder, name = os.path.split(os.path.abspath(os.fspath(target)))
    stem, ext = os.path.splitext(name)
    pattern = re.compile(re.escape(f".{stem}.tmp-") + r"(?:(?P<pid>\d+)-(?P<host>[0-9a-f]{8})-)?[0-9a-f]+"
                         + re.escape(ext) + r"\Z")
    host = _host_tag()
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    now = time.time()
    for entry in names:
        match = pattern.match(entry)
        if match is None:
            continue
        path = os.path.join(folder, entry)
        try:
            if match.group("pid") is not None:
                if match.group("host") != host or _process_alive(int(match.group("pid"))):
                    continue
            elif now - os.stat(path).st_mtime < LEGACY_STALE_AFTER_S:
                continue
            os.remove(path)
            removed.append(path)
        except OSError:
            continue
    return removed


def write_error(target: PathLike, err: BaseException, what: str = "cannot write") -> OutputWriteError:
    """An :class:`OutputWriteError` for ``err`` that names ``target`` (never a temporary file), with its errno."""
    reason = getattr(err, "strerror", None) or str(err) or type(err).__name__
    reason = " ".join(str(reason).split())
    code = getattr(err, "errno", None)
    if code == errno.ENOSPC:
        reason = "no space left on the device"
    elif code == errno.EFBIG:
        reason = "file too large (a file-size limit?)"
    error = OutputWriteError(f"{os.fspath(target)}: {what} ({reason})")
    error.errno = code
    error.strerror = reason
    error.filename = os.fspath(target)
    return error


class AtomicOutputFile:
    """Reserve a temporary file next to ``target``; :meth:`commit` renames it onto the target.

    The temporary file is created at once (exclusively, with the permissions a normal new file gets under
    the process umask), so two writers never share it. Use :attr:`temp_path` to write the content.

    Before that, the temporary files of ``target`` that killed writers left behind are deleted
    (:func:`remove_stale_temporaries`).

    Args:
        target: final path of the file. Its folder must exist.
        overwrite: whether an existing target may be replaced. False: refused here, and :meth:`commit` links the
            file into place without replacing one that appeared meanwhile.

    Raises:
        OutputPathError: the temporary file cannot be created (a missing folder, no permission, a read-only or
            pseudo file system); the message names ``target``, not the temporary file.
        OutputWriteError: it cannot be created for want of space (and :meth:`commit`: the rename fails).
        OutputExistsError: ``overwrite`` is False and the target exists (here or at :meth:`commit`).

    Example:
        >>> out = AtomicOutputFile("clip.mp4")  # doctest: +SKIP
        >>> write_video(out.temp_path)          # doctest: +SKIP
        >>> out.commit()                        # doctest: +SKIP
    """

    def __init__(self, target: PathLike, overwrite: bool = True) -> None:
        self.target = os.fspath(target)
        check_overwrite(self.target, overwrite)
        self.overwrite = overwrite
        remove_stale_temporaries(self.target)
        owner = f"{os.getpid()}-{_host_tag()}"
        while True:
            path = temporary_name(self.target, f"{owner}-{secrets.token_hex(4)}")
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:  # vanishingly rare: draw another token
                continue
            except OSError as err:  # e.g. a folder that refuses new files (/proc) despite looking writable
                if err.errno in (errno.ENOSPC, errno.EDQUOT):
                    raise write_error(self.target, err) from None
                folder = os.path.dirname(path)
                raise OutputPathError(f"{self.target}: cannot create a file in {folder} "
                                      f"({err.strerror or type(err).__name__})") from None
            os.close(fd)
            break
        self.temp_path = path
        self._done = False

    @property
    def done(self) -> bool:
        """True once :meth:`commit` or :meth:`discard` ran."""
        return self._done

    def commit(self) -> None:
        """Atomically move the temporary file onto the target (replacing an existing target)."""
        if self._done:
            raise RuntimeError(f"{self.target}: the temporary file was already committed or discarded")
        try:
            if self.overwrite:
                os.replace(self.temp_path, self.target)
            else:
                self._link_without_replacing()
        except OutputExistsError:
            raise
        except OSError as err:  # e.g. the target became a folder meanwhile: named, the temporary file not
            raise write_error(self.target, err, "cannot replace it") from None
        self._done = True

    def _link_without_replacing(self) -> None:
        # a hard link fails where the target exists, atomically; file systems without hard links get a check
        # followed by the rename (a file created in between would be replaced)
        try:
            os.link(self.temp_path, self.target)
        except FileExistsError:
            raise OutputExistsError(f"{self.target}: appeared while it was being written; not replaced") from None
        except OSError:
            check_overwrite(self.target, False)
            os.replace(self.temp_path, self.target)
            return
        os.remove(self.temp_path)

    @contextlib.contextmanager
    def errors_named(self) -> Iterator[None]:
        """Within the block, an ``OSError`` (no space left, an I/O error) becomes an :class:`OutputWriteError`
        naming :attr:`target`, not the temporary file the block writes.

        Example:
            >>> with out.errors_named(), open(out.temp_path, "w") as fh:  # doctest: +SKIP
            ...     fh.write(text)
        """
        try:
            yield
        except OutputWriteError:
            raise
        except OSError as err:
            raise self.write_error(err) from None

    def write_error(self, err: BaseException, what: str = "cannot write") -> OutputWriteError:
        """:func:`write_error` for this target."""
        return write_error(self.target, err, what)

    def fail(self, err: BaseException) -> NoReturn:
        """Raise :meth:`write_error` of ``err``."""
        raise self.write_error(err) from None

    def discard(self) -> None:
        """Delete the temporary file, leaving the target untouched. Safe to call more than once."""
        if self._done:
            return
        self._done = True
        try:
            os.remove(self.temp_path)
        except FileNotFoundError:
            pass


def write_json_atomically(path: PathLike, data: object) -> None:
    """Write ``data`` as indented JSON to ``path`` through an :class:`AtomicOutputFile` (no NaN / inf: use None)."""
    target = AtomicOutputFile(path)
    try:
        with target.errors_named(), open(target.temp_path, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1, allow_nan=False)
            fh.write("\n")
        target.commit()
    finally:
        target.discard()
