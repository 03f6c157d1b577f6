"""Atomic file output: write to a hidden temporary file, then rename it onto the target.

A file is written under a temporary name in the target's own folder (same file system, so the final
:func:`os.replace` is atomic) and renamed onto the target only when the writer finished cleanly. A crash or an
exception leaves the target as it was (missing, or the previous version untouched) and, through
:meth:`AtomicOutputFile.discard`, no temporary file behind.
"""

import json
import os
import secrets
from typing import Union

from stn_stab.io.errors import OutputPathError

__all__ = ["AtomicOutputFile", "temporary_name"]

PathLike = Union[str, "os.PathLike[str]"]


def temporary_name(target: PathLike, token: str) -> str:
    """Path of the hidden temporary file used to write ``target``.

    The temporary file lies in the target's folder and keeps its extension (FFmpeg picks the container
    format from it): ``out/clip.mp4`` -> ``out/.clip.tmp-<token>.mp4``.

    Args:
        target: final path of the file.
        token: random text that makes the name unique.

    Returns:
        The temporary path.
    """
    folder, name = os.path.split(os.path.abspath(os.fspath(target)))
    stem, ext = os.path.splitext(name)
    return os.path.join(folder, f".{stem}.tmp-{token}{ext}")


class AtomicOutputFile:
    """Reserve a temporary file next to ``target``; :meth:`commit` renames it onto the target.

    The temporary file is created at once (exclusively, with the permissions a normal new file gets under
    the process umask), so two writers never share it. Use :attr:`temp_path` to write the content.

    Args:
        target: final path of the file. Its folder must exist.

    Raises:
        OutputPathError: the temporary file cannot be created (a missing folder, no permission, a read-only or
            pseudo file system); the message names ``target``, not the temporary file.

    Example:
        >>> out = AtomicOutputFile("clip.mp4")  # doctest: +SKIP
        >>> write_video(out.temp_path)          # doctest: +SKIP
        >>> out.commit()                        # doctest: +SKIP
    """

    def __init__(self, target: PathLike) -> None:
        self.target = os.fspath(target)
        while True:
            path = temporary_name(self.target, secrets.token_hex(4))
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:  # vanishingly rare: draw another token
                continue
            except OSError as err:  # e.g. a folder that refuses new files (/proc) despite looking writable
                folder = os.path.dirname(path)
                raise OutputPathError(f"{self.target}: cannot create a file in {folder} "
                                      f"({err.strerror or type(err).__name__})") from err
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
        os.replace(self.temp_path, self.target)
        self._done = True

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
        with open(target.temp_path, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1, allow_nan=False)
            fh.write("\n")
        target.commit()
    finally:
        target.discard()
