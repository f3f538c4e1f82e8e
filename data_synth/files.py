"""Atomic file writes, the one helper every writer of the project uses.

A reader sees the old file or the new one, never half of one: the content goes to a file of the same
name in a temporary folder beside the target (a folder unique to the process and the call, so two
writers of the same output never share it; the same name, because ``torch.save`` records a file's
name inside it and identical builds must give identical bytes), which is then renamed over the target
(``os.replace`` is atomic on one file system). If writing fails, the temporary folder is removed and
the target is left as it was.
"""
from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path


def atomic_write(path, write) -> Path:
    """Call ``write(tmp_path)``, then rename ``tmp_path`` over ``path``; the parent folder is created."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"cannot write {path}: it is a directory")
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    folder.mkdir()
    tmp = folder / path.name
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def check_writable(folder) -> Path:
    """Fail now, not after an hour of training, if ``folder`` cannot hold our outputs."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"output folder {folder} exists and is not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / ".write-test", "")
        (folder / ".write-test").unlink()
    except OSError as e:
        raise PermissionError(f"cannot write to the output folder {folder}: {e.strerror or e}") from None
    return folder
