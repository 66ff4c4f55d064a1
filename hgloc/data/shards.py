""":class:`ShardDataset`, the training/evaluation view of prepared scenes.

A prepared scene is ``ROOT/<scene>/manifest.json`` plus HDF5 shards
``ROOT/<scene>/<split>-NNNNN.h5`` (written by :func:`hgloc.data.prepare.pipeline.prepare`; the schema
is read and written by :mod:`hgloc.data.prepare.schema`, whose names are re-exported here, and
documented in ``docs/data-format.md``). Each shard holds ``images (N, H, W, 3) uint8`` (RGB, smaller side
256, one image per chunk), ``q (N, 4) float32`` (wxyz, ``w >= 0``), ``t (N, 3) float32``
(camera centre, metres; ``world_from_cam``), ``seq (N,)`` and ``frame (N,)`` ints, and with
``--depth`` also ``depth (N, H, W) uint16`` (millimetres, 0 invalid).
"""

from __future__ import annotations

import bisect
import os
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from hgloc.core.errors import DataError
from hgloc.data.novel_views import depth_camera
from hgloc.data.prepare.schema import (
    MANIFEST_NAME,
    check_shard,
    load_manifest,
    pose_sources,
    read_pose_set,
)
from hgloc.data.prepare.schema import open_shard as _open

__all__ = ["ShardDataset"]


def _rebuild_command(root: Path, manifest: dict) -> str:
    """The command that rebuilds a missing or damaged shard of a prepared scene."""
    source = manifest.get("source")
    where = source.get("path") if isinstance(source, dict) else None
    return (
        f"`hgloc prepare --root {where or 'DATASET'} --out {root}` and the options its "
        "manifest's `options` records"
    )


class ShardDataset(Dataset):
    """Frames of one split of a prepared scene, as ``dict`` samples for a ``DataLoader``.

    ``ds[i]`` is ``{"image": uint8 (3, H, W), "q": float32 (4,), "t": float32 (3,),
    "seq": int, "frame": int}`` (wxyz quaternion with ``w >= 0``, camera centre ``t``;
    ``world_from_cam``). HDF5 files are opened lazily in each process, so the dataset is safe
    with ``DataLoader(num_workers > 0)``: no h5py handle is pickled.

    Attributes:
        manifest: the scene's manifest (dict).
        mean, std: per-channel image statistics of the train split, 0..1 scale (tuples of 3).
        image_size: ``(H, W)`` of the stored images.
        scene, split: as given.
        pose_source: the pose set read (the manifest's first when None was given).
        camera: with ``depth``, ``{"K", "label_from_color"}`` of
            :func:`hgloc.data.novel_views.depth_camera`; None without.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        scene: str,
        split: str,
        in_memory: bool = False,
        pose_source: str | None = None,
        depth: bool = False,
    ):
        """Open a split: read its manifest and every shard's poses and frame numbers.

        Args:
            root: the ``prepare`` output folder.
            scene: scene name.
            split: ``train`` or ``test``.
            in_memory: load every image of the split into one contiguous uint8 tensor up
                front (and, with ``depth``, every depth map); otherwise each sample is read
                from its shard.
            pose_source: the pose set whose ``q``/``t`` the samples carry (one of the
                manifest's ``pose_sources``, ``prepare --pose-source``); None: the first, the
                shards' own ``q``/``t``.
            depth: also give each sample's ``depth`` ``(1, H, W)`` int32 millimetres in the
                colour camera (``hgloc prepare --depth``; a :class:`DataError` naming it
                otherwise), and set ``camera`` (:func:`hgloc.data.novel_views.depth_camera`).

        Raises:
            DataError: naming the file, for a missing/bad manifest, split, pose set or shard.
        """
        self.root, self.scene, self.split = Path(root), scene, split
        self.manifest = load_manifest(root, scene)
        sources = pose_sources(self.manifest)
        if pose_source is not None and pose_source not in sources:
            raise DataError(
                f"{self.root / scene / MANIFEST_NAME}: no pose set {pose_source!r} (has: "
                f"{', '.join(sources)}; `hgloc prepare --pose-source` stores others)"
            )
        self.pose_source = pose_source or sources[0]
        own = self.pose_source == sources[0]  # the shards' q/t
        # With depth: the colour camera of the registered depth maps (DataError without them).
        self.camera = (
            depth_camera(self.manifest, self.root / scene, self.pose_source) if depth else None
        )
        splits = self.manifest["splits"]
        if split not in splits:
            raise DataError(
                f"{self.root / scene / MANIFEST_NAME}: no split {split!r} (has: {', '.join(splits)})"
            )
        self.mean = tuple(float(v) for v in self.manifest["mean"])
        self.std = tuple(float(v) for v in self.manifest["std"])
        self.image_size = tuple(int(v) for v in self.manifest["image_size"])
        self.files = [self.root / scene / s["file"] for s in splits[split]["shards"]]
        self.rebuild = _rebuild_command(self.root, self.manifest)
        q, t, seq, frame, counts = [], [], [], [], []
        for path, entry in zip(self.files, splits[split]["shards"]):
            with _open(path, self.rebuild) as f:
                counts.append(check_shard(f, int(entry["frames"])))
                if counts[-1] and tuple(f["images"].shape[1:3]) != self.image_size:
                    raise DataError(
                        f"{path}: images are {tuple(f['images'].shape[1:3])}, manifest says {self.image_size}"
                    )
                if depth and counts[-1] and "depth" not in f:
                    raise DataError(f"{path}: no depth dataset: run `hgloc prepare --depth` again")
                qts = (f["q"][()], f["t"][()]) if own else read_pose_set(f, self.pose_source)
                q.append(qts[0])
                t.append(qts[1])
                seq.append(f["seq"][()])
                frame.append(f["frame"][()])
        self._offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).tolist()
        self._q = torch.from_numpy(np.concatenate(q) if q else np.zeros((0, 4), np.float32))
        self._t = torch.from_numpy(np.concatenate(t) if t else np.zeros((0, 3), np.float32))
        self._seq = np.concatenate(seq).astype(np.int64) if seq else np.zeros(0, np.int64)
        self._frame = np.concatenate(frame).astype(np.int64) if frame else np.zeros(0, np.int64)
        self._handles: dict[int, h5py.File] = {}
        self._pid = os.getpid()
        self.images = self._load_images() if in_memory else None
        self.depths = self._load_images("depth") if in_memory and depth else None

    def _load_images(self, name: str = "images") -> torch.Tensor:
        h, w = self.image_size
        shape, dtype = ((h, w, 3), np.uint8) if name == "images" else ((h, w), np.uint16)
        out = np.empty((len(self), *shape), dtype=dtype)
        for k, path in enumerate(self.files):
            lo, hi = self._offsets[k], self._offsets[k + 1]
            if hi > lo:
                with _open(path, self.rebuild) as f:
                    f[name].read_direct(out[lo:hi])
        return torch.from_numpy(out) if name == "images" else out

    def __len__(self) -> int:
        """The number of frames in the split."""
        return self._offsets[-1]

    def __getstate__(self) -> dict:
        """The state to pickle, without the open HDF5 handles (each process opens its own)."""
        state = self.__dict__.copy()
        state["_handles"] = {}
        return state

    def _file(self, k: int) -> h5py.File:
        if self._pid != os.getpid():  # forked: never use the parent's handles
            self._handles, self._pid = {}, os.getpid()
        f = self._handles.get(k)
        if f is None:
            f = self._handles[k] = _open(self.files[k], self.rebuild)
        return f

    def _image(self, i: int) -> np.ndarray | torch.Tensor:
        if self.images is not None:
            return self.images[i]
        k = bisect.bisect_right(self._offsets, i) - 1
        return torch.from_numpy(self._file(k)["images"][i - self._offsets[k]])

    def _depth(self, i: int) -> torch.Tensor:
        """``(1, H, W)`` int32 millimetres (0 = none) of frame ``i``, in the colour camera."""
        if self.depths is not None:
            d = self.depths[i]
        else:
            k = bisect.bisect_right(self._offsets, i) - 1
            d = self._file(k)["depth"][i - self._offsets[k]]
        return torch.from_numpy(d.astype(np.int32))[None]

    def __getitem__(self, i: int) -> dict:
        """Return frame ``i`` (negative counts from the end) as the sample the class describes.

        Raises:
            IndexError: ``i`` outside ``-len(self) <= i < len(self)``.
        """
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"index {i} out of range for {n} frames of {self.scene}/{self.split}")
        i = int(i) % n
        sample = {
            "image": self._image(i).permute(2, 0, 1),
            "q": self._q[i],
            "t": self._t[i],
            "seq": int(self._seq[i]),
            "frame": int(self._frame[i]),
        }
        if self.camera is not None:
            sample["depth"] = self._depth(i)
        return sample

    def poses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(q (N, 4), t (N, 3))`` float32 of the whole split, without reading images."""
        return self._q.clone(), self._t.clone()

    def frame_ids(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(seq (N,), frame (N,))`` int64 numbers of every frame, reading no image."""
        return self._seq.copy(), self._frame.copy()

    def close(self) -> None:
        """Close the HDF5 files this process opened (they reopen on the next access)."""
        if self._pid == os.getpid():
            for f in self._handles.values():
                f.close()
        self._handles = {}

    def __del__(self):
        """Close the HDF5 files this process opened."""
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    def __repr__(self) -> str:
        """``ShardDataset('ROOT', 'scene', 'split', frames=N)``."""
        return (
            f"ShardDataset({str(self.root)!r}, {self.scene!r}, {self.split!r}, frames={len(self)})"
        )
