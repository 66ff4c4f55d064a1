"""Monte Carlo dropout forward passes: the sampling behind ``--samples`` of eval and localize.

Kendall & Cipolla, "Modelling uncertainty in deep learning for camera relocalization" (ICRA
2016: Bayesian PoseNet): each image goes through ``N`` *thinned* networks, the model in eval
mode (BatchNorm on its running statistics) with its dropout layers active; the pose is the
mean of the ``N`` poses (``t`` averaged, ``q`` the chordal mean, :func:`chordal_mean`) and their
spread is the uncertainty (:func:`summarize_samples`). What is made of the spread (Spearman
correlation, sparsification) is :mod:`hgloc.evaluation.uncertainty`'s.

Masks. Sample ``s`` is one fixed thinned network: its dropout masks come from a generator
seeded by ``(seed, s)`` and are the same for every image (one mask per feature, broadcast
over the batch). So an image's mean pose and spread do not depend on the batch it is in,
the batch size, or the device, and a run is reproducible from ``seed``.

One batched forward. The ``N`` passes are one forward of an ``N x B`` batch, never ``N``
loops over a loader. By default (``share="features"``) everything before the first dropout
layer, which is deterministic in eval mode, runs once on the ``B`` images and its output is
repeated ``N`` times at that layer (for hgloc's models only the regressor's last layers run
``N`` times); ``share="input"`` repeats the images instead (the same numbers, ``N`` times the
cost); ``share="auto"`` tries ``features`` and falls back to ``input`` for a model whose
branches do not allow it.
Memory is bounded: beyond :data:`CHUNK_ROWS` rows (samples x images) the samples run in
chunks, keeping only their poses, so the number of samples costs time, not memory.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
from collections.abc import Iterator, Sequence

import torch
from torch import nn

from hgloc.core.errors import HglocError
from hgloc.core.options import check_positive
from hgloc.geometry import rotation_error_deg

__all__ = [
    "CHUNK_ROWS",
    "SHARE_MODES",
    "chordal_mean",
    "dropout_layers",
    "mc_dropout_forward",
    "mc_dropout_pose",
    "sample_seed",
    "summarize_samples",
]

#: ``mc_dropout_forward(share=...)`` values.
SHARE_MODES = ("features", "input", "auto")
#: Rows (samples x images) of one forward pass: more samples run in chunks of this many rows,
#: so memory does not grow with ``samples`` (the poses do not depend on the chunking).
CHUNK_ROWS = 2048


def dropout_layers(model: nn.Module) -> list[nn.Dropout]:
    """Return the element-wise dropout layers (``nn.Dropout``) of ``model``, in module order.

    Args:
        model: the pose model (its submodules are searched).

    Raises:
        HglocError: the model has another kind of dropout (``Dropout2d``, ``AlphaDropout``...),
            which Monte Carlo sampling here does not support.
    """
    layers, other = [], []
    for name, m in model.named_modules():
        if type(m) is nn.Dropout:
            layers.append(m)
        elif isinstance(m, nn.modules.dropout._DropoutNd):
            other.append(f"{name} ({type(m).__name__})")
    if other:
        raise HglocError(
            f"Monte Carlo dropout supports nn.Dropout layers only; the model has {', '.join(other)}"
        )
    return layers


def sample_seed(seed: int, sample: int) -> int:
    """Return the generator seed of sample ``sample``'s dropout masks under run seed ``seed``.

    A 63-bit hash of both, so that nearby seeds and samples give unrelated masks.

    Args:
        seed: the run's seed (``--seed``).
        sample: the sample's index, from 0.
    """
    digest = hashlib.blake2b(f"hgloc-mc:{int(seed)}:{int(sample)}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & (2**63 - 1)


@contextlib.contextmanager
def _sampling(model: nn.Module, samples: Sequence[int], seed: int, expand: bool) -> Iterator[None]:
    """Within the block, every dropout layer of ``model`` applies the masks of ``samples``.

    The batch reaching a dropout layer is ``len(samples) x B`` (sample-major); with
    ``expand`` the first dropout layer to run repeats its ``B`` inputs that many times.
    """
    layers = dropout_layers(model)
    if not layers:
        raise HglocError(
            "the model has no dropout layer: Monte Carlo dropout (--samples) needs one "
            "(hgloc's regressor has one unless it was built with dropout 0 removed)"
        )
    n = len(samples)
    state = {"generators": None, "expanded": False}

    def start(module, args):  # forward pre-hook of the whole model: fresh masks per call
        state["generators"] = [torch.Generator().manual_seed(sample_seed(seed, s)) for s in samples]
        state["expanded"] = False

    def before(module, args):
        (x,) = args
        if expand and not state["expanded"]:
            state["expanded"] = True
            return (x.repeat(n, *([1] * (x.ndim - 1))),)
        return None

    def after(module, args, output):
        (x,) = args
        p = float(module.p)
        if x.shape[0] % n:
            raise RuntimeError(f"dropout input batch {x.shape[0]} is not a multiple of {n} samples")
        if p == 0.0:
            return x
        if p >= 1.0:
            return torch.zeros_like(x)
        shape = tuple(x.shape[1:])
        keep = torch.stack([torch.rand(shape, generator=g) >= p for g in state["generators"]])
        scale = keep.to(device=x.device, dtype=x.dtype) / (1.0 - p)
        return (x.reshape(n, -1, *shape) * scale[:, None]).reshape(x.shape)

    handles = [model.register_forward_pre_hook(start)]
    for layer in layers:
        handles.append(layer.register_forward_pre_hook(before))
        handles.append(layer.register_forward_hook(after))
    was_training = model.training
    model.eval()  # BatchNorm on running statistics; dropout layers act only through the hooks
    try:
        yield
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)


@torch.no_grad()
def mc_dropout_forward(
    model: nn.Module,
    x: torch.Tensor,
    samples: int,
    *,
    seed: int = 0,
    first_sample: int = 0,
    share: str = "auto",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the raw poses of ``samples`` thinned networks: ``q (S, B, 4)``, ``t (S, B, 3)``.

    One forward pass of the model (see the module docstring), or one per chunk of samples
    when ``samples x B`` exceeds :data:`CHUNK_ROWS`: ``x`` is the ``(B, 3, h, w)`` float
    batch the model takes. Sample ``k`` uses masks ``sample_seed(seed, first_sample +
    k)``, so ``samples=1, first_sample=k`` is pass ``k`` of ``samples=N`` on its own.

    Args:
        model: the pose model, ``x -> (q, t)``, with ``nn.Dropout`` layers; it runs in eval
            mode (and is put back in its mode afterwards).
        x: the normalised float crops ``(B, 3, h, w)``.
        samples: the number of thinned networks ``S``, at least 1.
        seed: the run's seed of the dropout masks.
        first_sample: the index of the first sample (the chunks' offset).
        share: ``"features"`` (the layers before the first dropout run once), ``"input"``
            (the images are repeated) or ``"auto"`` (``features``, else ``input``).

    Raises:
        HglocError: the model has no dropout layer, or one of another kind.
        ValueError: ``samples`` < 1 or an unknown ``share``.
    """
    check_positive("samples", samples)
    if share not in SHARE_MODES:
        raise ValueError(f"unknown share mode {share!r}: expected {', '.join(SHARE_MODES)}")
    chunk = max(1, CHUNK_ROWS // max(1, x.shape[0]))
    if samples > chunk:  # bounded memory: the samples in chunks, only their poses kept
        kw = {"seed": seed, "share": share}
        parts = [
            mc_dropout_forward(
                model, x, min(chunk, samples - k), first_sample=first_sample + k, **kw
            )
            for k in range(0, samples, chunk)
        ]
        return torch.cat([q for q, _ in parts]), torch.cat([t for _, t in parts])
    ids = list(range(first_sample, first_sample + samples))
    b = x.shape[0]

    def run(expand: bool):
        with _sampling(model, ids, seed, expand):
            inp = x if expand else x.repeat(samples, *([1] * (x.ndim - 1)))
            q, t = model(inp)
        if q.shape[0] != samples * b or t.shape[0] != samples * b:
            raise RuntimeError(f"the model returned {q.shape[0]} poses for {samples} x {b}")
        return q.float().view(samples, b, -1), t.float().view(samples, b, -1)

    if share == "input":
        return run(False)
    if share == "features":
        return run(True)
    try:
        return run(True)
    except RuntimeError:  # a branch that bypasses the first dropout: repeat the images
        return run(False)


def chordal_mean(q: torch.Tensor) -> torch.Tensor:
    """Return the chordal mean ``(B, 4)`` (unit, ``w >= 0``) of quaternions ``q (S, B, 4)``.

    The eigenvector of ``sum_s q_s q_s^T`` (members normalised first) with the largest
    eigenvalue, computed in float64: sign-invariant, the mean of scipy's ``Rotation.mean`` and
    kornia's ``average_quaternions``. An image with a non-finite or zero member gets NaN.

    Args:
        q: ``S`` wxyz quaternions per image, ``(S, B, 4)``, not necessarily unit; the result
            has their dtype.
    """
    qd = q.double()
    norm = qd.norm(dim=-1, keepdim=True)
    valid = (torch.isfinite(qd).all(-1) & (qd.abs().amax(-1) > 0)).all(0)  # (B,)
    out = torch.full(q.shape[1:], math.nan, dtype=torch.float64, device=q.device)
    if bool(valid.any()):
        u = (qd / norm)[:, valid]  # (S, b, 4)
        a = torch.einsum("sbi,sbj->bij", u, u) / q.shape[0]
        _, vecs = torch.linalg.eigh(a)
        m = vecs[..., -1]  # eigenvalues ascending
        m = m / m.norm(dim=-1, keepdim=True)
        out[valid] = torch.where(m[:, :1] < 0, -m, m)
    return out.to(q.dtype)


def summarize_samples(q: torch.Tensor, t: torch.Tensor) -> dict[str, torch.Tensor]:
    """Return the mean pose and its spread of pose samples ``q (S, B, 4)``, ``t (S, B, 3)``.

    One sample gives zero spreads; an image with a non-finite sample gets NaN.

    Args:
        q: sampled quaternions, wxyz ``(S, B, 4)``.
        t: sampled camera centres ``(S, B, 3)``, metres.

    Returns:
        ``{"q", "t", "t_spread_m", "r_spread_deg"}``, float32: ``q (B, 4)`` the chordal mean
        (``w >= 0``), ``t (B, 3)`` the mean, and ``(B,)`` the root mean square deviations
        from them in metres and degrees (see the module docstring).
    """
    q_mean = chordal_mean(q)
    td = t.double()
    t_mean = td.mean(0)
    t_spread = ((td - t_mean).pow(2).sum(-1).mean(0)).sqrt()
    angles = rotation_error_deg(q.double(), q_mean.double().expand_as(q))  # (S, B)
    r_spread = angles.pow(2).mean(0).sqrt()
    return {
        "q": q_mean.float(),
        "t": t_mean.float(),
        "t_spread_m": t_spread.float(),
        "r_spread_deg": r_spread.float(),
    }


def mc_dropout_pose(
    model: nn.Module, x: torch.Tensor, samples: int, **kwargs
) -> dict[str, torch.Tensor]:
    """Return :func:`summarize_samples` of :func:`mc_dropout_forward`: the mean pose and spread.

    Args:
        model: the pose model, with ``nn.Dropout`` layers.
        x: the normalised float crops ``(B, 3, h, w)``.
        samples: the number of Monte Carlo dropout passes.
        **kwargs: the keyword arguments of :func:`mc_dropout_forward` (``seed``, ``share``, ...).
    """
    return summarize_samples(*mc_dropout_forward(model, x, samples, **kwargs))
