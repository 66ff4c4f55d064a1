"""Local features of the refinement: kornia SIFT (no weights) or DISK + LightGlue (weights on disk).

:class:`FeatureExtractor` turns ``(3, H, W)`` uint8 RGB images into keypoints and
descriptors, and matches two frames' features:

- ``"sift"`` (the default): :class:`kornia.feature.SIFTFeatureScaleSpace` (DoG scale-space
  extrema refined to sub-pixel, RootSIFT descriptors, at most ``max_keypoints`` per image;
  needs no weights; kornia's per-level ``SIFTFeature`` puts keypoints on the pixel grid of
  coarse pyramid levels, a 2-4 px error that PnP feels), matched with
  :func:`kornia.feature.match_smnn` (mutual nearest neighbours passing Lowe's ratio test).
- ``"disk"``: :class:`kornia.feature.DISK` matched with :class:`kornia.feature.LightGlue`,
  only with their weights already on disk: the files kornia's own downloads leave in the torch
  hub cache (:func:`hub_weight_paths`), or files given as ``weights``. Nothing is ever
  downloaded: a missing file is a :class:`~hgloc.core.errors.DataError` saying where to put it.

Keypoints are ``(N, 2)`` float32 ``(u, v)`` pixels with pixel centres at integer
coordinates (kornia's convention, the one of the manifest's intrinsics).

Both are backends in :data:`FEATURES`, the ``--features`` choices; another is a class with
the same four members (:class:`SiftBackend` shows them) and one :func:`register_features`
(docs/extending.md).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import kornia.feature as KF
import torch
from kornia.color import rgb_to_grayscale

from hgloc.core.errors import DataError
from hgloc.core.lazy import load_plugins
from hgloc.core.registry import register
from hgloc.core.shapes import check_shape

__all__ = [
    "FEATURES",
    "SIFT_BACKEND",
    "DiskLightGlueBackend",
    "FeatureExtractor",
    "Features",
    "SiftBackend",
    "hub_weight_paths",
    "register_features",
]

#: ``{kind: (file name in <torch hub>/checkpoints, where kornia downloads it from)}``.
_HUB_FILES = {
    "disk": ("depth-save.pth", "https://huggingface.co/kornia/disk (depth-save.pth)"),
    "lightglue": (
        "disk_lightglue_v0-1_arxiv-pth",
        "https://github.com/cvg/LightGlue/releases (v0.1_arxiv/disk_lightglue.pth)",
    ),
}

#: The descriptor backend of kornia's scale-space SIFT: "pyramid" reuses the Gaussian images
#: (4x faster on CPU than "patch" at 1,000 features; docs/refinement.md has the comparison).
SIFT_BACKEND = "pyramid"

Features = dict  # {"keypoints": (N, 2) float32, "descriptors": (N, D) float32, "scores": (N,)}


def hub_weight_paths() -> dict[str, Path]:
    """Return where DISK's and LightGlue's weights are looked for in the torch hub cache.

    ``{"disk": <hub>/checkpoints/depth-save.pth, "lightglue": <hub>/checkpoints/
    disk_lightglue_v0-1_arxiv-pth}``, the names kornia's ``DISK.from_pretrained("depth")``
    and ``LightGlue("disk")`` cache their downloads under (``<hub>`` is
    :func:`torch.hub.get_dir`, ``$TORCH_HOME/hub``).
    """
    checkpoints = Path(torch.hub.get_dir()) / "checkpoints"
    return {kind: checkpoints / name for kind, (name, _) in _HUB_FILES.items()}


def _weight_files(weights: dict | None) -> dict[str, Path]:
    """The DISK and LightGlue files to load: given ones first, else the hub cache's."""
    given = {k: Path(os.fspath(v)) for k, v in (weights or {}).items()}
    unknown = sorted(set(given) - set(_HUB_FILES))
    if unknown:
        raise ValueError(f"weights keys must be among {sorted(_HUB_FILES)}, got {unknown}")
    files = {**hub_weight_paths(), **given}
    missing = [kind for kind, path in files.items() if not path.is_file()]
    if missing:
        lines = "; ".join(
            f"{kind}: {files[kind]} (from {_HUB_FILES[kind][1]}, or pass weights={{{kind!r}: FILE}})"
            for kind in missing
        )
        raise DataError(
            f"DISK + LightGlue weights not found, and hgloc never downloads them: {lines}"
        )
    return files


def _load_state(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # a truncated or foreign file
        raise DataError(f"{path}: not a torch weights file ({err})") from err


def _load_disk(path: Path) -> torch.nn.Module:
    state = _load_state(path)
    disk = KF.DISK()
    try:
        disk.load_state_dict(state.get("extractor", state))
    except (RuntimeError, AttributeError) as err:
        raise DataError(f"{path}: not DISK weights ({str(err).splitlines()[0]})") from err
    return disk.eval()


def _load_lightglue(path: Path) -> torch.nn.Module:
    state = _load_state(path)
    glue = KF.LightGlue(None, input_dim=128)  # LightGlue("disk")'s architecture, no download
    for i in range(glue.conf.n_layers):  # the released files' older key names, as kornia renames
        for old, new in (
            (f"self_attn.{i}", f"transformers.{i}.self_attn"),
            (f"cross_attn.{i}", f"transformers.{i}.cross_attn"),
        ):
            state = {k.replace(old, new): v for k, v in state.items()}
    missing, unexpected = glue.load_state_dict(state, strict=False)
    learned = set(dict(glue.named_parameters()))
    if any(k in learned for k in missing) or unexpected:
        raise DataError(f"{path}: not LightGlue weights for DISK (missing {len(missing)} tensors)")
    return glue.eval()


class SiftBackend:
    """kornia's scale-space SIFT (RootSIFT), matched by mutual nearest neighbours and a ratio.

    What every backend has: ``detector`` (what a feature cache records: features of another
    detector are stale), ``to(device)``, ``extract`` and ``match``; built as
    ``Backend(max_keypoints, weights)``.
    """

    detector = f"kornia.SIFTFeatureScaleSpace/{SIFT_BACKEND}"

    def __init__(self, max_keypoints: int, weights: dict | None = None) -> None:
        """Build the detector (SIFT needs no weights).

        Args:
            max_keypoints: most keypoints kept per image (the strongest).
            weights: ignored.
        """
        self.module = KF.SIFTFeatureScaleSpace(
            max_keypoints, upright=False, rootsift=True, descriptor_backend=SIFT_BACKEND
        )

    def to(self, device) -> SiftBackend:
        """Move the detector to ``device``; return the backend.

        Args:
            device: a ``torch.device`` or its name.
        """
        self.module.to(device)
        return self

    def extract(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return ``(keypoints (N, 2), descriptors (N, 128), scores (N,))`` of one image.

        Args:
            x: the image ``(1, 3, H, W)``, float RGB in ``[0, 1]``, on the backend's device.
        """
        lafs, responses, descs = self.module(rgb_to_grayscale(x))
        keep = responses[0] > 0  # the empty slots of an image with fewer keypoints
        return KF.get_laf_center(lafs)[0][keep], descs[0][keep], responses[0][keep]

    def match(self, a: Features, b: Features, size: tuple[int, int], ratio: float) -> torch.Tensor:
        """Return ``(M, 2)`` index pairs of mutual nearest neighbours passing Lowe's ratio.

        Args:
            a: the first image's features, on the backend's device.
            b: the second image's.
            size: ``(H, W)`` of both images (unused by SIFT).
            ratio: Lowe's ratio (smaller is stricter).
        """
        _, idx = KF.match_smnn(a["descriptors"], b["descriptors"], ratio)
        return idx.long().reshape(-1, 2)


class DiskLightGlueBackend:
    """kornia's DISK matched by LightGlue, with their weights from disk only."""

    detector = "kornia.DISK/depth"

    def __init__(self, max_keypoints: int, weights: dict | None = None) -> None:
        """Load DISK and LightGlue from the given files or the torch hub cache.

        Args:
            max_keypoints: most keypoints kept per image.
            weights: ``{"disk": FILE, "lightglue": FILE}`` overriding the hub cache's files
                (:func:`hub_weight_paths`), or None.

        Raises:
            DataError: a weight file missing (the message names where it goes) or not
                DISK's or LightGlue's.
        """
        files = _weight_files(weights)
        self.max_keypoints = int(max_keypoints)
        self.disk, self.glue = _load_disk(files["disk"]), _load_lightglue(files["lightglue"])

    def to(self, device) -> DiskLightGlueBackend:
        """Move both networks to ``device``; return the backend.

        Args:
            device: a ``torch.device`` or its name.
        """
        self.disk.to(device)
        self.glue.to(device)
        return self

    def extract(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return ``(keypoints (N, 2), descriptors (N, 128), scores (N,))`` of one image.

        Args:
            x: the image ``(1, 3, H, W)``, float RGB in ``[0, 1]``, on the backend's device.
        """
        f = self.disk(x, n=self.max_keypoints, pad_if_not_divisible=True)[0]
        return f.keypoints, f.descriptors, f.detection_scores

    def match(self, a: Features, b: Features, size: tuple[int, int], ratio: float) -> torch.Tensor:
        """Return ``(M, 2)`` index pairs LightGlue matches.

        Args:
            a: the first image's features, on the backend's device.
            b: the second image's.
            size: ``(H, W)`` of both images (LightGlue normalises keypoints by it).
            ratio: unused (LightGlue decides by itself).
        """
        device = a["descriptors"].device
        wh = torch.tensor([[size[1], size[0]]], dtype=torch.float32, device=device)
        data = {
            name: {
                "keypoints": f["keypoints"][None],
                "descriptors": f["descriptors"][None],
                "image_size": wh,
            }
            for name, f in (("image0", a), ("image1", b))
        }
        return self.glue(data)["matches"][0].long().reshape(-1, 2)


#: The local features by name (the ``--features`` choices, a live mapping): name -> backend
#: class, built as ``Backend(max_keypoints, weights)``.
FEATURES: dict[str, Callable] = {}


def register_features(name: str, backend: Callable, *, replace: bool = False) -> Callable:
    """Register a local-feature backend as ``--features NAME``; return it.

    Args:
        name: the ``--features`` value, also in the cache's file name (lowercase letters,
            digits, ``-``, ``_``).
        backend: a class (or factory) taking ``(max_keypoints, weights)`` whose instances
            have ``detector``, ``to``, ``extract`` and ``match`` as :class:`SiftBackend`'s.
        replace: allow replacing a registered backend of that name.

    Raises:
        ValueError: a bad name, a name taken (without ``replace``), or a backend that is not
            callable.
    """
    return register(FEATURES, "features", name, backend, replace=replace)


register_features("sift", SiftBackend)
register_features("disk", DiskLightGlueBackend)


class FeatureExtractor:
    """Detect, describe and match local features of uint8 RGB frames (a :data:`FEATURES` backend)."""

    def __init__(
        self,
        kind: str = "sift",
        max_keypoints: int = 1000,
        weights: dict | None = None,
        ratio: float = 0.9,
        device="cpu",
    ):
        """Build the backend ``kind`` (for ``"disk"``, loading DISK and LightGlue from disk).

        Args:
            kind: one of :data:`FEATURES` (``sift``, ``disk``, or a registered one).
            max_keypoints: most keypoints kept per image (the strongest); at least 8.
            weights: ``"disk"``: ``{"disk": FILE, "lightglue": FILE}`` overriding the hub cache
                files (:func:`hub_weight_paths`); ignored by ``"sift"``.
            ratio: Lowe's ratio of the SIFT matcher.
            device: where detection, description and matching run (``"cpu"``, ``"cuda"``, a
                :class:`torch.device`); features come back on the CPU either way.

        Raises:
            ValueError: an unknown ``kind``, or ``max_keypoints`` under 8.
            DataError: ``"disk"`` without its weight files (the message names where they go).
        """
        load_plugins()  # HGLOC_PLUGINS' backends
        if kind not in FEATURES:
            raise ValueError(f"features must be one of {tuple(FEATURES)}, got {kind!r}")
        if max_keypoints < 8:
            raise ValueError(f"max_keypoints must be >= 8, got {max_keypoints}")
        self.kind, self.max_keypoints, self.ratio = kind, int(max_keypoints), float(ratio)
        self.device = torch.device(device)
        self._backend = FEATURES[kind](self.max_keypoints, weights).to(self.device)
        #: What a cache of these features records (features of another detector are stale).
        self.detector = self._backend.detector

    @torch.inference_mode()
    def extract(self, image: torch.Tensor) -> Features:
        """Return the features of one ``(3, H, W)`` uint8 RGB image.

        Args:
            image: the uint8 RGB image ``(3, H, W)``.

        Returns:
            ``{"keypoints": (N, 2) float32 (u, v), "descriptors": (N, D) float32,
            "scores": (N,) float32}`` on the CPU, ``N <= max_keypoints``.
        """
        check_shape(image, "3, H, W", "image")
        kp, desc, score = self._backend.extract(image[None].to(self.device).float() / 255.0)
        return {
            "keypoints": kp.float().cpu().contiguous(),
            "descriptors": desc.float().cpu().contiguous(),
            "scores": score.float().cpu().contiguous(),
        }

    @torch.inference_mode()
    def match(
        self, a: Features, b: Features, size: tuple[int, int], ratio: float | None = None
    ) -> torch.Tensor:
        """Return ``(M, 2)`` int64 index pairs ``(i in a, j in b)`` of matched features.

        Args:
            a: :meth:`extract` output of the first image.
            b: :meth:`extract` output of the second.
            size: ``(H, W)`` of both images (LightGlue normalises keypoints by it).
            ratio: the SIFT matcher's Lowe ratio (None: the extractor's ``ratio``).
        """
        if len(a["descriptors"]) == 0 or len(b["descriptors"]) == 0:
            return torch.zeros((0, 2), dtype=torch.int64)
        a, b = ({k: v.to(self.device) for k, v in f.items()} for f in (a, b))
        pairs = self._backend.match(a, b, size, self.ratio if ratio is None else ratio)
        return pairs.cpu()
