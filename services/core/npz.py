"""The shapes of the arrays in an ``.npz`` file, read from their headers alone.

A loader checks them against its limits (protocol/limits.py) before ``np.load`` allocates
anything: a compressed member's header may claim any size, and loading it would allocate that
much before failing.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np


class NpzHeaderError(ValueError):
    """The file is not an .npz archive of .npy arrays."""


def shapes(path: str | Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """``{name: (shape, dtype)}`` of every array in the archive (names without ``.npy``)."""
    out: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with z.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                out[info.filename[:-4]] = (tuple(int(n) for n in shape), dtype)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise NpzHeaderError(f"{path} is not a readable .npz archive ({type(exc).__name__}: {exc})") from None
    return out


def nbytes(heads: dict[str, tuple[tuple[int, ...], np.dtype]]) -> int:
    """Bytes the arrays of ``shapes(path)`` take once loaded."""
    return sum(int(np.prod(shape, dtype=np.float64)) * dtype.itemsize for shape, dtype in heads.values())


def rows(heads: dict[str, tuple[tuple[int, ...], np.dtype]], name: str) -> int:
    """Length of the first axis of array ``name`` (0 when it is missing or a scalar)."""
    shape = heads.get(name, ((),))[0]
    return int(shape[0]) if shape else 0
