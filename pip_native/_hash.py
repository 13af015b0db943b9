"""The one file hash of the package: the datasets' manifests record their sources with it, the readers tell two
files with the same content apart with it, and checkpoints and weights record their dataset and source with it."""

from __future__ import annotations

import hashlib

__all__ = ["file_sha256"]

_BLOCK = 1 << 22  #: bytes read at a time


def file_sha256(path) -> str:
    """The sha256 (hex) of the file's bytes, read in blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_BLOCK), b""):
            h.update(block)
    return h.hexdigest()
