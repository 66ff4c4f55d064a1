"""One shape check for the tensors that cross hgloc's public boundaries.

``check_shape(x, "*, 4", "quaternion")`` raises ``ValueError("quaternion must have shape
(*, 4), got (2, 3)")``. A spec is comma-separated dimensions: an integer (that size), a
name (any size, e.g. ``B``, ``H``) or ``*`` (any number of leading dimensions, first only).
Importing it needs no torch (anything with ``.shape`` works).
"""

from __future__ import annotations

__all__ = ["check_shape"]


def _parse(spec: str) -> tuple[bool, list[int | None]]:
    dims = [d.strip() for d in spec.split(",") if d.strip()]
    star = bool(dims) and dims[0] == "*"
    return star, [int(d) if d.isdigit() else None for d in (dims[1:] if star else dims)]


def check_shape(x, spec: str, name: str) -> None:
    """Raise ValueError naming ``name`` unless ``x.shape`` matches ``spec`` (see the module doc).

    Args:
        x: a tensor or array (anything with ``.shape``).
        spec: the expected shape, comma-separated: integers, names (any size) and a leading
            ``*`` (any number of leading dimensions), e.g. ``"*, 4"`` or ``"B, 3, H, W"``.
        name: what ``x`` is, as the error message names it (``"quaternion"``).

    Raises:
        ValueError: ``x.shape`` does not match ``spec``.
    """
    star, dims = _parse(spec)
    shape = tuple(x.shape)
    tail = shape[len(shape) - len(dims) :] if len(dims) <= len(shape) else None
    ok = tail is not None and (star or len(shape) == len(dims))
    ok = ok and all(want is None or got == want for got, want in zip(tail, dims))
    if not ok:
        raise ValueError(
            f"{name} must have shape ({spec.replace(' ', '').replace(',', ', ')}), got {shape}"
        )
