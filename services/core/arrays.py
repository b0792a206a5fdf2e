"""What is wrong with a wire array, said the way every endpoint says it.

One check for the arrays a request carries (``protocol.common.NDArray``): dtype, number of
dimensions, fixed sizes and the bounds of the leading size N. The sentence names the array, what
it must be and what came: ``safe must be bool (N, 13) with 1 <= N <= 64, got int8 (3, 13)``.
A service answers it as ``bad_request`` naming the field (``services.mesh.runtime.check_array``);
this module imports no Zenoh.
"""

from __future__ import annotations

from protocol.common import NDArray


def array_problem(a: NDArray, name: str, dtype: str | tuple[str, ...], shape: tuple[int | str, ...],
                  n: tuple[int, int] | None = None, why: str = "") -> str | None:
    """None when ``a`` fits, else the sentence saying what ``name`` must be and what it is.

    ``dtype``: the dtype, or several taken (the sentence names the first). ``shape``: one entry a
    dimension, an int for a fixed size or a letter ("N") for a free one. ``n``: (lo, hi), inclusive
    bounds of the first size. ``why``: words that follow the shape as written, e.g. ", one per map".
    """
    dtypes = (dtype,) if isinstance(dtype, str) else dtype
    fits = (a.dtype in dtypes and len(a.shape) == len(shape)
            and all(got == want for got, want in zip(a.shape, shape) if isinstance(want, int))
            and (n is None or n[0] <= a.shape[0] <= n[1]))
    if fits:
        return None
    bounds = f" with {n[0]} <= {shape[0]} <= {n[1]}" if n else ""
    return f"{name} must be {dtypes[0]} {_sizes(shape)}{bounds}{why}, got {a.dtype} {_sizes(a.shape)}"


def _sizes(shape) -> str:
    """(N, 13), (5,), (): as Python writes a tuple."""
    return "(" + ", ".join(map(str, shape)) + ("," if len(shape) == 1 else "") + ")"
