"""Output paths checked before a command runs, so that a bad path costs no run time and names
the option it came from."""

from __future__ import annotations

import tempfile
from pathlib import Path


def writable_file(path: str | Path, option: str) -> Path:
    """``path`` as a file this process can write, its folder created if missing; OSError naming
    ``option`` otherwise. Checked by opening the file for appending (a file made by the check is
    removed again); a symbolic link is kept."""
    output = Path(path)
    if output.is_dir():
        raise IsADirectoryError(f"{option}: {path} is a folder, expected a file name")
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        target = output.resolve()  # through a symbolic link, which is kept
        existed = target.exists()
        with open(target, "a"):
            pass
        if not existed:
            target.unlink()
    except OSError as error:
        raise OSError(f"{option}: cannot write {path}: {error.strerror or error}") from error
    return output


def writable_folder(path: str | Path, option: str) -> Path:
    """``path`` as a folder this process can write files into, created if missing; OSError
    naming ``option`` otherwise (checked with a temporary file, removed again)."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"{option}: {path} is a file, expected a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise OSError(f"{option}: cannot write into {path}: {error.strerror or error}") from error
    return folder
