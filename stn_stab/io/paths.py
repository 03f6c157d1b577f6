"""Checks on an output video path, done before any work starts."""

import os
from typing import Tuple, Union

from stn_stab.io.errors import OutputExistsError, OutputPathError

__all__ = ["SUPPORTED_OUTPUT_EXTENSIONS", "check_output_path", "check_output_target", "check_overwrite",
           "check_writable_file", "same_file"]

PathLike = Union[str, "os.PathLike[str]"]

# Containers that hold H.264 video with arbitrary timestamps (VFR), a display matrix and common audio.
# AVI (no VFR, no rotation) and WebM (no H.264) are left out on purpose.
SUPPORTED_OUTPUT_EXTENSIONS: Tuple[str, ...] = (".mp4", ".m4v", ".mov", ".mkv")


def check_output_target(output_path: PathLike, overwrite: bool = True) -> None:
    """Check that a video can be written at ``output_path``.

    Args:
        output_path: the file to be written. It may exist (it is then replaced atomically on success) unless
            ``overwrite`` is False.
        overwrite: whether an existing file may be replaced (see :func:`check_overwrite`).

    Raises:
        OutputPathError: the extension is not one of :data:`SUPPORTED_OUTPUT_EXTENSIONS` (case-insensitive),
            the path is a folder, or its folder is missing, not a folder or not writable.
        OutputExistsError: the file exists and ``overwrite`` is False.
    """
    output = os.fspath(output_path)
    ext = os.path.splitext(output)[1].lower()
    if ext not in SUPPORTED_OUTPUT_EXTENSIONS:
        shown = ext if ext else "no extension"
        allowed = ", ".join(SUPPORTED_OUTPUT_EXTENSIONS)
        raise OutputPathError(f"{output}: unsupported output extension ({shown}); use one of {allowed}")
    check_writable_file(output, overwrite)


def check_overwrite(path: PathLike, overwrite: bool) -> None:
    """The overwrite policy, as ffmpeg's ``-y`` / ``-n``: an existing ``path`` is replaced only where ``overwrite``.

    A dangling symlink counts as existing (writing would replace the link).

    Raises:
        TypeError: ``overwrite`` is not a bool.
        OutputExistsError: ``path`` exists and ``overwrite`` is False.
    """
    if not isinstance(overwrite, bool):
        raise TypeError(f"overwrite must be a bool, got {type(overwrite).__name__}")
    output = os.fspath(path)
    if not overwrite and os.path.lexists(output):
        raise OutputExistsError(f"{output}: exists already, and replacing it was not allowed (overwrite)")


def check_writable_file(path: PathLike, overwrite: bool = True) -> None:
    """Check that a file can be created (or replaced) at ``path``: any output, a video or a side file.

    Args:
        path: the file.
        overwrite: whether an existing file may be replaced (:func:`check_overwrite`).

    Raises:
        OutputPathError: the path is a folder, or its folder is missing, not a folder or not writable.
        OutputExistsError: the file exists and ``overwrite`` is False.
    """
    output = os.fspath(path)
    if os.path.isdir(output):
        raise OutputPathError(f"{output}: is a folder, not a file")
    check_overwrite(output, overwrite)
    folder = os.path.dirname(os.path.abspath(output))
    if not os.path.exists(folder):
        raise OutputPathError(f"{output}: output folder {folder} does not exist")
    if not os.path.isdir(folder):
        raise OutputPathError(f"{output}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputPathError(f"{output}: output folder {folder} is not writable")


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name the same file (symlinks, hard links); False when either does not exist."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:  # also catches hard links and case-insensitive file systems
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist: they cannot be the same file
        return False


def check_output_path(input_path: PathLike, output_path: PathLike, overwrite: bool = True) -> None:
    """Check an output path against its input before any work starts.

    Args:
        input_path: the video that will be read (it is never opened for writing).
        output_path: the video that will be written.
        overwrite: whether an existing output may be replaced; a command line asks for it (ffmpeg's ``-y``)
            and passes False otherwise. True by default, as ``open(path, "w")`` does.

    Raises:
        OutputPathError: the output is the input file itself (same real path, symlink or hard link), or
            :func:`check_output_target` fails.
        OutputExistsError: the output exists and ``overwrite`` is False.
    """
    output = os.fspath(output_path)
    source = os.fspath(input_path)
    if same_file(source, output):
        raise OutputPathError(f"{output}: output is the input file itself ({source}); choose another name")
    check_output_target(output, overwrite)
