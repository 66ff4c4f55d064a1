"""Per-image pose uncertainty by Monte Carlo dropout (Kendall & Cipolla, "Modelling
uncertainty in deep learning for camera relocalization", ICRA 2016: Bayesian PoseNet).

``hgloc localize --samples N`` and ``hgloc eval --samples N`` run each image through ``N``
*thinned* networks: the model in eval mode (BatchNorm uses its running statistics) with its
dropout layers active. The pose reported is the mean of the ``N`` poses and its spread is
the uncertainty:

- **mean pose**: ``t_mean`` the average of the ``N`` translations; ``q_mean`` their chordal
  mean, the unit eigenvector of ``sum_s q_s q_s^T`` with the largest eigenvalue (Markley et
  al. 2007; the same as ``kornia.geometry.quaternion.average_quaternions`` and scipy's
  ``Rotation.mean``, computed here for a whole batch at once), sign ``w >= 0``.
- **translation spread** (metres): ``sqrt(mean_s ||t_s - t_mean||^2)``, the root mean square
  distance of the samples from their mean (the square root of the trace of their covariance,
  normalised by ``N``).
- **rotation spread** (degrees): ``sqrt(mean_s angle(q_s, q_mean)^2)``, the root mean square
  of the angles (:func:`hgloc.geometry.rotation_error_deg`) between each sample and the mean
  rotation.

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
chunks, keeping only their poses, so ``--samples`` (at most :data:`MAX_SAMPLES`) costs time,
not memory.

Evaluation of the spread (:func:`uncertainty_summary`): the Spearman rank correlation of
spread and error over the test frames, for translation and rotation, and the
*sparsification curve*: the median error of the most certain ``X%`` of the frames (smallest
spread first), ``X = 10, 20, ..., 100``, beside the oracle curve (frames ordered by their
actual error, the best any uncertainty could do). A useful uncertainty gives a positive
correlation and a curve that falls as frames of large spread are removed.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from torch import nn

from hgloc.errors import HglocError
from hgloc.geometry import rotation_error_deg
from hgloc.options import check_positive, option

__all__ = [
    "CHUNK_ROWS",
    "FRACTIONS",
    "MAX_SAMPLES",
    "SHARE_MODES",
    "check_samples",
    "chordal_mean",
    "dropout_layers",
    "mc_dropout_forward",
    "mc_dropout_pose",
    "rankdata",
    "sample_seed",
    "samples_option",
    "seed_option",
    "sparsification",
    "spearman",
    "summarize_samples",
    "uncertainty_summary",
]

#: Fractions of the frames kept, most certain first, in a sparsification curve.
FRACTIONS = tuple(round(0.1 * k, 1) for k in range(1, 11))
#: ``mc_dropout_forward(share=...)`` values.
SHARE_MODES = ("features", "input", "auto")
#: Largest ``--samples`` (``hgloc eval`` and ``hgloc localize``).
MAX_SAMPLES = 1000
#: Rows (samples x images) of one forward pass: more samples run in chunks of this many rows,
#: so memory does not grow with ``samples`` (the poses do not depend on the chunking).
CHUNK_ROWS = 2048


def dropout_layers(model: nn.Module) -> list[nn.Dropout]:
    """Return the element-wise dropout layers (``nn.Dropout``) of ``model``, in module order.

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
    """Return the generator seed of sample ``sample``'s dropout masks under run seed ``seed``."""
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

    Returns ``q (B, 4)`` (chordal mean, ``w >= 0``), ``t (B, 3)`` (mean), ``t_spread_m (B,)``
    and ``r_spread_deg (B,)`` (root mean square deviations, see the module docstring), all
    float32. One sample gives zero spreads; an image with a non-finite sample gets NaN.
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
    """Return :func:`summarize_samples` of :func:`mc_dropout_forward` (keyword arguments go to it)."""
    return summarize_samples(*mc_dropout_forward(model, x, samples, **kwargs))


def rankdata(x) -> np.ndarray:
    """Return the ranks (1..n, ties averaged) of the 1-D array ``x``: scipy's ``rankdata``."""
    x = np.asarray(x, dtype=np.float64).ravel()
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x), dtype=np.float64)
    ranks[order] = np.arange(1, len(x) + 1)
    values, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.zeros(len(values))
    np.add.at(sums, inverse, ranks)
    return (sums / counts)[inverse]


def spearman(x, y) -> float:
    """Return the Spearman rank correlation of ``x`` and ``y`` over the pairs where both are finite.

    The Pearson correlation of their ranks (ties averaged), as ``scipy.stats.spearmanr``;
    NaN with fewer than 3 finite pairs or when either side is constant.
    """
    x = np.asarray(torch.as_tensor(x).double().cpu(), dtype=np.float64).ravel()
    y = np.asarray(torch.as_tensor(y).double().cpu(), dtype=np.float64).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return math.nan
    rx, ry = rankdata(x[ok]), rankdata(y[ok])
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float((rx * rx).sum() * (ry * ry).sum()))
    return float((rx * ry).sum() / den) if den > 0 else math.nan


def sparsification(error, order_by, fractions: Sequence[float] = FRACTIONS) -> list[float]:
    """Return the median ``error`` of the ``fraction`` of frames with the smallest ``order_by``.

    For each fraction ``f`` the first ``max(1, floor(f * n + 0.5))`` frames in the order of
    ``order_by`` (ascending; NaN counts as the largest) are kept. NaN errors count as ``inf``
    (as in :func:`hgloc.metrics.summarize`). Medians are numpy's (mean of the middle two).
    """
    err = np.asarray(torch.as_tensor(error).double().cpu(), dtype=np.float64).ravel()
    key = np.asarray(torch.as_tensor(order_by).double().cpu(), dtype=np.float64).ravel()
    err = np.where(np.isnan(err), np.inf, err)
    key = np.where(np.isnan(key), np.inf, key)
    order = np.argsort(key, kind="mergesort")
    n = len(err)
    if n == 0:
        return [math.nan for _ in fractions]
    return [float(np.median(err[order[: max(1, math.floor(f * n + 0.5))]])) for f in fractions]


def _finite(v: float) -> float | None:
    """NaN (undefined) as None; inf kept (written as ``Infinity``, as summary medians are)."""
    if v is None or math.isnan(v):
        return None
    return float(v) if math.isinf(v) else round(float(v), 6)


def uncertainty_summary(
    t_err, r_err, t_spread, r_spread, *, samples: int, seed: int,
    fractions: Sequence[float] = FRACTIONS,
) -> dict:  # fmt: skip
    """Return the ``uncertainty`` block of ``summary.json``: correlations and sparsification.

    Keys: ``method``, ``samples``, ``seed``, ``median_translation_spread_m``,
    ``median_rotation_spread_deg``, ``spearman_translation``, ``spearman_rotation`` (spread
    against error; None when undefined); medians of frames that include an invalid (NaN)
    error are ``inf``, and ``sparsification``: ``fractions``, and for
    ``translation_m`` and ``rotation_deg`` the curve ordered by spread (``by_spread``) and by
    the error itself (``oracle``); ``most_certain_25pct``: the median errors of the quarter of
    the frames with the smallest spread.
    """
    t_spread_np = np.asarray(torch.as_tensor(t_spread).double(), dtype=np.float64)
    r_spread_np = np.asarray(torch.as_tensor(r_spread).double(), dtype=np.float64)

    def med(v):
        v = v[np.isfinite(v)]
        return float(np.median(v)) if len(v) else math.nan

    curves = {}
    for key, err, spread in (("translation_m", t_err, t_spread), ("rotation_deg", r_err, r_spread)):
        curves[key] = {
            "by_spread": [_finite(v) for v in sparsification(err, spread, fractions)],
            "oracle": [_finite(v) for v in sparsification(err, err, fractions)],
        }
    return {
        "method": "Monte Carlo dropout: mean pose (chordal mean rotation) of the samples; "
        "spread = RMS deviation from it",
        "samples": int(samples),
        "seed": int(seed),
        "median_translation_spread_m": _finite(med(t_spread_np)),
        "median_rotation_spread_deg": _finite(med(r_spread_np)),
        "spearman_translation": _finite(spearman(t_spread, t_err)),
        "spearman_rotation": _finite(spearman(r_spread, r_err)),
        "sparsification": {"fractions": [float(f) for f in fractions], **curves},
        "most_certain_25pct": {
            "translation_m": _finite(sparsification(t_err, t_spread, [0.25])[0]),
            "rotation_deg": _finite(sparsification(r_err, r_spread, [0.25])[0]),
        },
    }


# -- the --samples and --seed options of hgloc eval and hgloc localize -------------------------


def samples_option(effect: str):
    """Return the ``samples`` field of a command's config: its Monte Carlo dropout passes.

    ``effect`` is what the command makes of the passes, set into the shared help text
    ("Monte Carlo dropout: N >= 2 stochastic forward passes per image{effect}; 0 = one
    plain pass"). Check the value with :func:`check_samples`.
    """
    return option(
        0,
        help=f"Monte Carlo dropout: N >= 2 stochastic forward passes per image{effect}; "
        "0 = one plain pass",
    )


def seed_option():
    """Return the ``seed`` field of a command's config: the seed of the dropout masks."""
    return option(0, help="seed of the dropout masks with --samples")


def check_samples(samples) -> None:
    """Check a ``samples`` setting: 0 (one plain pass) or at least 2 passes.

    Raises:
        ValueError: ``samples`` is 1, negative, above :data:`MAX_SAMPLES` or not an integer.
    """
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0 or samples == 1:
        raise ValueError(
            f"samples must be 0 (one plain pass) or at least 2 Monte Carlo dropout passes, got {samples!r}"
        )
    if samples > MAX_SAMPLES:
        raise ValueError(
            f"samples must be at most {MAX_SAMPLES} Monte Carlo dropout passes, got {samples} "
            "(the spread of 1000 passes is already stable to a fraction of a percent)"
        )
