"""The one pose estimator: images in, camera poses and their diagnostics out.

Every pose hgloc reports comes from here: ``hgloc eval`` (and the validation during
training, through :func:`hgloc.evaluation.predict.predict`), ``hgloc localize``, ``hgloc
refine``, and the exported model (:class:`hgloc.deploy.model.DeployModel` wraps
:class:`PoseNetwork`, the network stage, with its preprocessing). pixloc's habit: a new step
is added once, here, and every entry point has it.

The stages, in order:

1. **network** (:meth:`PoseEstimator.network`): the checkpoint's model on the centre crop of
   each image, normalised with the training scene's statistics
   (:class:`hgloc.data.augment.EvalTransform`), one plain pass or the mean of ``samples``
   Monte Carlo dropout passes (:mod:`hgloc.inference.dropout`);
2. **refinement** (:meth:`PoseEstimator.refine`, optional): each valid network pose refined
   against the training frames' RGB-D by a refiner (:class:`hgloc.refine.Refiner`); a pose
   it does not accept stays the network's, with the reason;
3. **the labels' convention**: camera-to-world of the camera the labels are of (7-Scenes'
   original poses: the depth camera), ``q`` unit ``(w, x, y, z)`` with ``w >= 0``, ``t`` the
   camera centre in metres; an output that is no pose (NaN, inf or a zero quaternion) is a
   row of NaN in ``q`` and ``valid`` False.

Images are uint8 RGB ``(B, 3, H, W)`` at the size the data was stored at (the smaller side
the checkpoint's ``image_size``): a shard's frames as they are, a camera's image rescaled by
:func:`hgloc.data.augment.resize_smaller_side` (what localize does).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import torch
from torch import nn

from hgloc.core.errors import HglocError
from hgloc.data.augment import EvalTransform
from hgloc.geometry import canonical_quaternion
from hgloc.inference.dropout import dropout_layers, mc_dropout_pose

__all__ = ["Estimate", "PoseEstimator", "PoseNetwork", "valid_poses"]


class PoseNetwork(nn.Module):
    """Normalised crops ``(B, 3, h, w)`` float -> ``q (B, 4)`` (unit, ``w >= 0``), ``t (B, 3)``.

    The model and the canonical sign, in operations ``torch.export`` and ONNX take (no data-
    dependent branch): a zero quaternion gives NaN. Both outputs are float32.
    """

    def __init__(self, model: nn.Module):
        """Wrap ``model``.

        Args:
            model: the pose model: normalised crops ``(B, 3, h, w)`` -> raw ``(q, t)``.
        """
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``q (B, 4)`` unit wxyz with ``w >= 0`` and ``t (B, 3)`` metres, float32.

        Args:
            x: normalised float crops ``(B, 3, h, w)`` (:meth:`PoseEstimator.crops`).
        """
        q, t = self.model(x)
        q = q.float()
        q = q / q.norm(dim=-1, keepdim=True)
        return torch.where(q[..., :1] < 0, -q, q), t.float()


def valid_poses(q: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Return ``(B,)`` bool: rows of ``q (B, 4)``, ``t (B, 3)`` that are a pose.

    A pose has finite numbers and a quaternion that is not zero.

    Args:
        q: quaternions ``(B, 4)``, wxyz, not necessarily unit.
        t: camera centres ``(B, 3)``.
    """
    ok = torch.isfinite(q).all(-1) & torch.isfinite(t).all(-1)
    return ok & (q.abs().amax(-1) >= torch.finfo(q.dtype).tiny)


@dataclass
class Estimate:
    """Poses of a batch of ``B`` images, CPU tensors, the labels' convention.

    Attributes:
        q: ``(B, 4)`` float32, unit ``(w, x, y, z)``, ``w >= 0``; NaN rows where ``valid`` is
            False.
        t: ``(B, 3)`` float32, the camera centre in world coordinates (metres).
        valid: ``(B,)`` bool, the network gave a pose.
        spread: with Monte Carlo dropout, ``t_spread_m (B,)``, ``r_spread_deg (B,)`` and the
            plain pass's ``q_single (B, 4)``, ``t_single (B, 3)``; else empty.
        q_network: ``(B, 4)`` the network's pose before refinement (``q`` when not refined).
        t_network: ``(B, 3)`` likewise.
        refined: one refiner result per image (``None`` for an invalid network pose), or
            ``None`` when no refinement ran.
    """

    q: torch.Tensor
    t: torch.Tensor
    valid: torch.Tensor
    spread: dict[str, torch.Tensor] = field(default_factory=dict)
    q_network: torch.Tensor | None = None
    t_network: torch.Tensor | None = None
    refined: list[Any] | None = None

    def __post_init__(self):
        """Default ``q_network`` and ``t_network`` to ``q`` and ``t`` (a pose not refined)."""
        if self.q_network is None:
            self.q_network = self.q
        if self.t_network is None:
            self.t_network = self.t


class PoseEstimator:
    """Images -> :class:`Estimate`: the network, then the optional refinement."""

    def __init__(
        self,
        model: nn.Module | None,
        crop_size: Sequence[int] = (224, 224),
        mean: Sequence[float] | None = None,
        std: Sequence[float] | None = None,
        *,
        device: torch.device | str = "cpu",
        samples: int = 0,
        seed: int = 0,
        refiner=None,
    ):
        """Build the estimator; the model is moved to ``device`` and put in eval mode.

        Args:
            model: the pose model (``PoseModel``; anything returning ``(q, t)`` of normalised
                crops), or None for an estimator that only refines given poses.
            crop_size: ``(h, w)`` of the centre crop the model takes, pixels.
            mean: the training scene's RGB mean (0..1 scale), 3 numbers.
            std: its RGB standard deviation, 3 numbers.
            device: where the model runs.
            samples: 0 (one plain pass) or the number of Monte Carlo dropout passes.
            seed: the seed of the dropout masks.
            refiner: an object with ``refine(image (3, H, W) uint8, q (4,), t (3,))`` returning
                a result with ``q``, ``t`` and ``accepted`` (:class:`hgloc.refine.Refiner`), or
                None.

        Raises:
            HglocError: ``samples`` for a model without dropout layers.
        """
        self.device = torch.device(device)
        self.samples, self.seed, self.refiner = int(samples), int(seed), refiner
        #: Wall time spent in :meth:`refine` so far, seconds.
        self.refine_seconds = 0.0
        self.net = None if model is None else PoseNetwork(model).to(self.device).eval()
        self.crop_size = tuple(int(v) for v in crop_size)
        self.augment = None
        if model is not None:
            self.augment = EvalTransform(self.crop_size, mean, std).to(self.device)
        if self.net is not None and self.samples and not dropout_layers(self.net.model):
            raise HglocError(
                "the model has no dropout layer; --samples (Monte Carlo dropout) needs one"
            )

    @classmethod
    def from_checkpoint(cls, ckpt: dict, model: nn.Module, **kwargs) -> PoseEstimator:
        """Return the estimator of a loaded checkpoint and its model, with its crop and stats.

        Args:
            ckpt: the checkpoint dict (:func:`hgloc.checkpoint.load_checkpoint`); its
                ``crop_size`` and ``stats`` are used.
            model: its model (:func:`hgloc.checkpoint.model_from_checkpoint`).
            **kwargs: the keyword arguments of :class:`PoseEstimator` (``device``,
                ``samples``, ``seed``, ``refiner``).
        """
        stats = ckpt["stats"]
        return cls(model, tuple(ckpt["crop_size"]), stats["mean"], stats["std"], **kwargs)

    def __call__(self, images: torch.Tensor | Sequence[torch.Tensor]) -> Estimate:
        """Return the :class:`Estimate` of uint8 images: the network, then the refinement.

        Args:
            images: uint8 RGB, a ``(B, 3, H, W)`` batch or a sequence of ``(3, H, W)``
                images (as :meth:`crops` takes them).
        """
        est = self.network(images)
        return self.refine(images, est) if self.refiner is not None else est

    @torch.no_grad()
    def network(self, images: torch.Tensor | Sequence[torch.Tensor]) -> Estimate:
        """Return the network's :class:`Estimate` of uint8 images (as :meth:`crops` takes them).

        Args:
            images: uint8 RGB, a ``(B, 3, H, W)`` batch or a sequence of ``(3, H, W)`` images.

        Raises:
            ValueError: the estimator has no model.
        """
        if self.net is None:
            raise ValueError("this PoseEstimator has no model: it only refines given poses")
        x = self.crops(images)
        q1, t1 = self.net(x)
        q1, t1 = q1.cpu(), t1.cpu()
        spread: dict[str, torch.Tensor] = {}
        q, t = q1, t1
        if self.samples:
            m = mc_dropout_pose(self.net.model, x, self.samples, seed=self.seed)
            q, t = m["q"].float().cpu(), m["t"].float().cpu()
            spread = {
                "t_spread_m": m["t_spread_m"].cpu(),
                "r_spread_deg": m["r_spread_deg"].cpu(),
                "q_single": canonical_quaternion(q1, invalid="nan"),
                "t_single": t1,
            }
        return _estimate(q, t, spread)

    def crops(self, images: torch.Tensor | Sequence[torch.Tensor]) -> torch.Tensor:
        """Return the model's input ``(B, 3, h, w)`` float: normalised centre crops of uint8 images.

        Args:
            images: uint8 RGB, a ``(B, 3, H, W)`` batch, or a sequence of ``(3, H, W)``
                images of any sizes (each cropped on its own).
        """
        if isinstance(images, torch.Tensor):
            return self.augment(images.to(self.device))
        return torch.cat([self.augment(im.to(self.device)[None]) for im in images])

    def refine(self, images: torch.Tensor | Sequence[torch.Tensor], coarse: Estimate) -> Estimate:
        """Return ``coarse`` with each valid pose refined by the refiner.

        Args:
            images: uint8 ``(B, 3, H, W)`` or a sequence of ``(3, H, W)``: the images the
                poses are of (the size the refiner's intrinsics are for).
            coarse: the poses to refine (the network's, or any method's: see
                :meth:`given`).

        Raises:
            ValueError: no refiner.
            DataError: an image of another size than the refiner's intrinsics say.
        """
        if self.refiner is None:
            raise ValueError("this PoseEstimator has no refiner")
        start = time.perf_counter()
        q, t = coarse.q.clone(), coarse.t.clone()
        results: list[Any] = []
        for i in range(q.shape[0]):
            if not bool(coarse.valid[i]):
                results.append(None)
                continue
            res = self.refiner.refine(images[i].cpu(), coarse.q[i], coarse.t[i])
            results.append(res)
            if res.accepted:
                q[i] = canonical_quaternion(torch.as_tensor(res.q).float())
                t[i] = torch.as_tensor(res.t).float()
        self.refine_seconds += time.perf_counter() - start
        return replace(coarse, q=q, t=t, q_network=coarse.q, t_network=coarse.t, refined=results)

    @staticmethod
    def given(q: torch.Tensor, t: torch.Tensor) -> Estimate:
        """Return an :class:`Estimate` of given poses (another method's, to refine).

        Rows that are no pose are invalid.

        Args:
            q: quaternions ``(B, 4)``, wxyz, camera-to-world; made canonical here.
            t: camera centres ``(B, 3)``, metres.
        """
        return _estimate(torch.as_tensor(q).float(), torch.as_tensor(t).float())


def _estimate(q: torch.Tensor, t: torch.Tensor, spread: dict | None = None) -> Estimate:
    """The :class:`Estimate` of raw poses: ``q`` canonical (NaN rows for no rotation), ``valid``."""
    qc = canonical_quaternion(q, invalid="nan")
    valid = valid_poses(q, t) & torch.isfinite(qc).all(-1)
    return Estimate(qc, t, valid, spread or {})
