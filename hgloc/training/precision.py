"""Numeric precision of training: ``--precision fp32|tf32|bf16|auto``.

- ``fp32``: float32 storage and math; on CUDA TF32 tensor-core math is switched *off*
  for matmuls and cuDNN convolutions (PyTorch leaves cuDNN's TF32 on by default).
- ``tf32``: float32 storage, TF32 tensor-core math for matmuls and convolutions on CUDA
  (``torch.set_float32_matmul_precision("high")`` and ``cudnn.allow_tf32``): ~10 bits of
  mantissa in products, float32 accumulation. On CPU it is ``fp32``.
- ``bf16``: float32 storage, bf16 autocast of the network body. The regressor's output
  layers, the quaternion normalisation and the loss stay float32 (see
  :class:`~hgloc.models.heads.PoseRegressor`).
- ``auto``: ``bf16`` on GPUs with native bf16 (compute capability >= 8), else ``fp32``.

:func:`precision_context` applies a resolved precision for the duration of a run and
restores the global flags afterwards.
"""

from __future__ import annotations

from contextlib import contextmanager, nullcontext
from typing import TYPE_CHECKING

from hgloc.core.errors import HglocError

if TYPE_CHECKING:  # torch is imported where needed: the CLI reads PRECISIONS without it
    import torch

__all__ = ["PRECISIONS", "autocast", "precision_context", "resolve_precision"]

#: ``--precision`` values.
PRECISIONS = ("auto", "fp32", "tf32", "bf16")


def resolve_precision(device: torch.device, precision: str) -> str:
    """Return ``"fp32"``, ``"tf32"`` or ``"bf16"`` for a ``--precision`` value on ``device``.

    Args:
        device: the training device (``auto`` asks a CUDA device its compute capability).
        precision: a :data:`PRECISIONS` value.

    Raises:
        HglocError: an unknown precision.
    """
    if precision not in PRECISIONS:
        raise HglocError(f"unknown precision {precision!r}: expected {', '.join(PRECISIONS)}")
    if precision == "auto":
        # bf16 autocast pays off on tensor cores with native bf16 (Ampere, compute 8.x, and
        # newer); older GPUs emulate it, so "auto" keeps fp32 there.
        import torch

        native = device.type == "cuda" and torch.cuda.get_device_capability(device)[0] >= 8
        return "bf16" if native else "fp32"
    if precision == "tf32" and device.type != "cuda":
        return "fp32"  # TF32 is a CUDA tensor-core mode; CPUs compute float32
    return precision


def autocast(device: torch.device, resolved: str):
    """Return the autocast context of a resolved precision (a no-op unless ``bf16``).

    Args:
        device: the device the forward pass runs on.
        resolved: a :func:`resolve_precision` result.
    """
    if resolved != "bf16":
        return nullcontext()
    import torch

    return torch.autocast(device.type, dtype=torch.bfloat16)


@contextmanager
def precision_context(device: torch.device, resolved: str):
    """Set the float32 matmul/convolution math of ``resolved`` on CUDA; restore it on exit.

    TF32 is on for ``tf32`` only; on a CPU device nothing is changed.

    Args:
        device: the training device.
        resolved: a :func:`resolve_precision` result.
    """
    if device.type != "cuda":
        yield
        return
    import torch

    saved = (torch.get_float32_matmul_precision(), torch.backends.cudnn.allow_tf32)
    tf32 = resolved == "tf32"
    torch.set_float32_matmul_precision("high" if tf32 else "highest")
    torch.backends.cudnn.allow_tf32 = tf32
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(saved[0])
        torch.backends.cudnn.allow_tf32 = saved[1]
