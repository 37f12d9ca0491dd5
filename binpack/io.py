"""Atomic file writes: the one writer behind every result, checkpoint and sequence file.

:func:`write_atomic` writes to a temporary file beside the target (``.<name>.<random>``) and
renames it into place, so a reader never sees a half-written file and an interrupted write
leaves the previous version (and no temporary file) behind. :func:`save_torch` is its
``torch.save`` form (checkpoints, ``.pt`` sequence files), the same object always the same bytes.

Example:
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> write_atomic(folder / "a" / "note.txt", "hello\\n").read_text()
    'hello\\n'
    >>> write_atomic(folder / "blob.bin", b"\\x00\\x01").read_bytes()
    b'\\x00\\x01'
    >>> write_atomic(folder / "made.txt", lambda temporary: temporary.write_text("by a writer")).read_text()
    'by a writer'
    >>> sorted(p.name for p in folder.iterdir())  # no temporary files left
    ['a', 'blob.bin', 'made.txt']
    >>> first = save_torch(folder / "t1.pt", {"x": [1, 2]}).read_bytes()
    >>> first == save_torch(folder / "t2.pt", {"x": [1, 2]}).read_bytes()  # the same object, the same bytes
    True
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable, Union

Content = Union[str, bytes, Callable[[Path], object]]


def write_atomic(path: str | os.PathLike, content: Content) -> Path:
    """Write ``content`` to ``path`` through a temporary file in the same folder, then rename.

    ``content`` is text (written as UTF-8), bytes, or a callable that writes the file at the
    temporary path it is given (``lambda temporary: torch.save(payload, temporary)``). The
    folder is created when missing; the file gets mode 0644. Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    temporary = Path(name)
    try:
        if callable(content):
            os.close(handle)
            content(temporary)
        else:
            with os.fdopen(handle, "wb") as stream:
                stream.write(content.encode("utf-8") if isinstance(content, str) else bytes(content))
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    finally:
        if temporary.exists():
            temporary.unlink()
    return path


def check_output_file(path: str | os.PathLike, label: str, inputs=()) -> Path:
    """``path`` as a file a CLI may write, checked before any work: a ``ValueError`` naming
    ``label`` when it is a folder, lies under a file, is one of the ``inputs`` it reads, or lies
    where no file can be made (:func:`check_output_folder`'s test).

    >>> check_output_file("summary.json", "--out")
    PosixPath('summary.json')
    >>> check_output_file(".", "--out")
    Traceback (most recent call last):
    ...
    ValueError: --out . is a directory, not a file
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{label} {path} is a directory, not a file")
    if path.exists() and any(path.resolve() == Path(source).resolve() for source in inputs):
        raise ValueError(f"{label} {path} is an input of this command; it would be overwritten")
    check_output_folder(path.parent, label, shown=path)
    return path


def check_output_folder(path: str | os.PathLike, label: str, shown=None) -> Path:
    """``path`` as a folder a command may write into, checked before any work: a ``ValueError``
    naming ``label`` (and ``shown``, default ``path``) when it, or a folder above it, is a file, or
    when its nearest existing folder takes no new file (tried with a temporary one, removed at once).

    >>> check_output_folder("outputs/eval/rs-dbl", "eval.out")
    PosixPath('outputs/eval/rs-dbl')
    """
    path = Path(path)
    shown = path if shown is None else shown
    blocking = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise ValueError(f"{label} {shown}: {blocking} is a file, not a folder")
    existing = next(p for p in (path, *path.parents) if p.exists())  # "." or "/" at the last
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise ValueError(f"{label} {shown}: no file can be written in {existing} ({error.strerror or error})") from None
    return path


def save_torch(path: str | os.PathLike, obj) -> Path:
    """``torch.save(obj)`` to ``path`` atomically, written through an open file: the zip's folder
    is then named ``archive``, not after the temporary file, so the same object always makes the
    same bytes (records key on files' SHA-256: an export again of an unchanged run keeps it)."""
    import torch  # here, not at the top: the module's text and bytes writers need no torch

    def save(temporary: Path) -> None:
        with open(temporary, "wb") as stream:
            torch.save(obj, stream)

    return write_atomic(path, save)
