"""Output paths checked before a command runs, so that a bad path costs no run time and names
the option it came from. A check leaves nothing behind: the folders it had to create are
removed again, so a run that fails later (a bad input file) leaves no empty output folder;
the writers create them."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

#: The process's umask, read once (reading it means setting it, which would race with threads
#: creating files): a file written through :func:`replaced_atomically` gets the permissions a
#: plain ``open(path, "w")`` would give it, not the owner-only ones of a temporary file.
_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def replaced_atomically(path: str | Path) -> Iterator[Path]:
    """Yields a temporary file's path beside ``path`` (its folder created) to write; when the
    block ends without an error, the temporary file replaces ``path`` at once (``os.replace``),
    so that a reader or a second writer never sees half a file; otherwise it is removed and
    ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    temporary = Path(name)
    try:
        yield temporary
        os.chmod(temporary, 0o666 & ~_UMASK)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def _missing_folders(folder: Path) -> list[Path]:
    """The folders on the way to ``folder`` that do not exist yet, deepest first, each as the
    path that reaches it (``a/../b`` reaches ``b`` through ``a``, which may be missing too)."""
    parts = folder.parts
    prefixes = [Path(*parts[: i + 1]) for i in range(len(parts))]
    missing = [path for path in prefixes if path.name != ".." and not (path.exists() or path.is_symlink())]
    return missing[::-1]


def _remove(folders: list[Path]) -> None:
    """Removes ``folders`` (deepest first) where they are empty: the ones a check created."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:
            continue


def writable_file(path: str | Path, option: str) -> Path:
    """``path`` as a file this process can write; OSError naming ``option`` otherwise. Checked
    by opening the file for appending in its folder (created for the check if missing); a file
    or folder made by the check is removed again, and a symbolic link is kept."""
    output = Path(path)
    if output.is_dir():
        raise IsADirectoryError(f"{option}: {path} is a folder, expected a file name")
    created = _missing_folders(output.parent)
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
    finally:
        _remove(created)
    return output


def writable_folder(path: str | Path, option: str) -> Path:
    """``path`` as a folder this process can write files into; OSError naming ``option``
    otherwise. Checked with a temporary file in it (the folder created for the check if
    missing); the file and the folders made by the check are removed again."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"{option}: {path} is a file, expected a folder")
    created = _missing_folders(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise OSError(f"{option}: cannot write into {path}: {error.strerror or error}") from error
    finally:
        _remove(created)
    return folder
