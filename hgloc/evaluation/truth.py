"""Ground truths of a scene's test frames: ``hgloc eval --truth`` and ``hgloc score --truth``.

``hgloc eval --truth``: a scene prepared with several pose sets (``hgloc prepare
--pose-source original,sfm``, see :mod:`hgloc.data.prepare.posesets`) has one pose per set
for the same test frames; the predictions are made once and measured against each set. The
summary gains a ``truth`` block: ``{"trained_on": source, "sources": {source:
summarize(...)}}`` (:func:`hgloc.metrics.summarize`), and ``hgloc eval`` prints one table
with a column per source (:func:`hgloc.reporting.tables.truth_table`). ``trained_on`` is
:func:`hgloc.checkpoint.trained_pose_source`: a checkpoint from before pose sets were recorded
was trained on ``original``, and is scored against it whatever the manifest lists first.

``hgloc score --truth DIR``: :func:`dataset_truth` reads the test split of a dataset folder
as ``{scene: {benchmark name: (q, t)}}``, camera-to-world (:mod:`hgloc.evaluation.score`'s
convention), named as ``hgloc eval`` names its ``estimates.txt``
(:func:`hgloc.evaluation.outputs.frame_name`). The poses are of the camera the source says:

- a prepared dataset (a scene folder with ``manifest.json``, or the ``prepare`` output folder
  holding several): the pose set ``pose_source`` of its shards (default: the manifest's first,
  what ``hgloc train`` trains on by default). ``original`` is the dataset's own poses (for
  7-Scenes the Kinect **depth** camera's); ``dslam`` and ``sfm`` the pGT files' (the **RGB**
  camera's);
- a 7-Scenes scene folder or dataset root (``TestSplit.txt``, ``seq-XX/frame-XXXXXX.pose.txt``,
  or the official archives): ``original`` (the default) is ``pose.txt`` as it is, the
  **depth** camera, the poses hgloc trains on and ``estimates.txt`` holds for a scene prepared
  with the default source; ``dslam`` is the **RGB** camera, ``pose.txt @
  inv(COLOR_FROM_DEPTH)`` (:data:`~hgloc.data.readers.sevenscenes.layout.COLOR_FROM_DEPTH`),
  what the D-SLAM pGT files hold; ``sfm`` exists only in the pGT files;
- a 12-Scenes room folder, apartment folder or root (``split.txt``, ``data/frame-XXXXXX.*``):
  ``original`` only, the room's ``pose.txt`` (frames whose pose holds ``INF`` have none and are
  left out, as ``prepare`` leaves them out).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hgloc.core.errors import DataError
from hgloc.data.prepare.schema import MANIFEST_NAME, list_prepared_scenes, pose_sources
from hgloc.data.readers.base import Problems
from hgloc.data.readers.formats import DEFAULT_FORMAT, formats
from hgloc.data.readers.registry import FormatDescriptor
from hgloc.data.readers.sevenscenes.layout import COLOR_FROM_DEPTH
from hgloc.data.shards import ShardDataset
from hgloc.evaluation.outputs import frame_name
from hgloc.geometry import compose_poses, matrix_to_pose
from hgloc.metrics import pose_errors, summarize

__all__ = ["check_truth", "dataset_truth", "truth_summary"]


def check_truth(ds: ShardDataset, sources) -> None:
    """Check that the scene of ``ds`` has every pose set in ``sources``, before any work.

    Args:
        ds: the test split of the scene evaluated.
        sources: the pose set names ``--truth`` asks for (``original``, ``dslam``, ``sfm``).

    Raises:
        DataError: naming the manifest and the sets it has.
    """
    have = pose_sources(ds.manifest)
    missing = [s for s in sources if s not in have]
    if missing:
        raise DataError(
            f"{ds.root / ds.scene / MANIFEST_NAME}: --truth {','.join(missing)}: no such pose "
            f"set (has: {', '.join(have)}; `hgloc prepare --pose-source` stores others)"
        )


def truth_summary(ds: ShardDataset, sources, pred: dict) -> dict:
    """Return the ``truth`` block: predictions measured against each of several pose sets.

    The block is ``{"trained_on": ds.pose_source, "sources": {source: summarize(...)}}``, one
    :func:`hgloc.metrics.summarize` per set, of the same test frames.

    Args:
        ds: the split the predictions were made over.
        sources: the pose set names to measure against (:func:`check_truth` checked them).
        pred: :func:`~hgloc.evaluation.predict.predict`'s dict over ``ds``.

    Raises:
        DataError: a pose set whose frames are not the predictions' (a damaged scene).
    """
    block = {}
    seq, frame = pred["seq"].numpy(), pred["frame"].numpy()
    for source in sources:
        other = ShardDataset(ds.root, ds.scene, ds.split, pose_source=source)
        o_seq, o_frame = other.frame_ids()
        if not (np.array_equal(o_seq, seq) and np.array_equal(o_frame, frame)):
            raise DataError(f"{ds.root / ds.scene}: pose set {source!r} lists other frames")
        q, t = other.poses()
        block[source] = summarize(*pose_errors(pred["q_pred"], pred["t_pred"], q, t))
        other.close()
    return {"trained_on": ds.pose_source, "sources": block}


# -- hgloc score --truth DIR --------------------------------------------------------------------


def dataset_truth(path, pose_source: str | None = None) -> dict[str, dict] | None:
    """Return ``{scene: {benchmark name: (q, t)}}`` of the test split of a dataset folder.

    ``q`` (wxyz, ``w >= 0``) and ``t`` (the camera centre) are camera-to-world lists; which
    camera, and what ``pose_source`` may be, the module docstring says per kind of folder.

    Args:
        path: a prepared dataset (one scene or the ``prepare`` output folder), or a raw
            dataset folder (a 7-Scenes scene or root; a 12-Scenes room, apartment or root).
        pose_source: the pose set to read (``original``, ``dslam``, ``sfm``); None for the
            default: a prepared scene's first, a raw folder's ``original``.

    Returns:
        None when ``path`` is none of a prepared dataset, a 7-Scenes scene or root, or a
        12-Scenes room, apartment or root (tried in that order: the prepared data, then
        every format whose descriptor has ``truth`` forms, in listing order).

    Raises:
        DataError: naming the file: a pose set the folder does not have, or what the readers
            refuse (a missing split file, sequence or pose file, a pose that is no pose).
    """
    path = Path(path)
    if (path / MANIFEST_NAME).is_file():  # one prepared scene: ROOT/<scene>/
        real = path.resolve()
        return {real.name: _prepared_truth(real.parent, real.name, pose_source)}
    prepared = list_prepared_scenes(path)
    if prepared:
        return {scene: _prepared_truth(path, scene, pose_source) for scene in prepared}
    for fmt in formats():
        scenes = fmt.find_scenes(path) if fmt.truth and fmt.find_scenes is not None else []
        if scenes:
            return {scene: _raw_truth(path, fmt, scene, pose_source) for scene in scenes}
    return None


def _prepared_truth(root: Path, scene: str, pose_source: str | None) -> dict:
    ds = ShardDataset(root, scene, "test", pose_source=pose_source)
    dataset = ds.manifest.get("dataset", DEFAULT_FORMAT)
    (seq, frame), (q, t) = ds.frame_ids(), ds.poses()
    ds.close()
    names = [frame_name(s, f, dataset) for s, f in zip(seq.tolist(), frame.tolist())]
    return dict(zip(names, zip(q.double().tolist(), t.double().tolist())))


def _raw_truth(root: Path, fmt: FormatDescriptor, scene: str, pose_source: str | None) -> dict:
    with fmt.open_scene(root, scene) as src:
        allowed = fmt.truth  # dslam: the Kinect's RGB camera (7-Scenes' COLOR_FROM_DEPTH)
        if pose_source not in (None, *allowed):
            raise DataError(
                f"{src.path}: --pose-source {pose_source}: a {fmt.title} folder gives "
                f"{' and '.join(allowed)} poses; for {pose_source}, pass its pGT files "
                f"(<scene>_test.txt) or a scene prepared with --pose-source {pose_source}"
            )
        records = src.list_split("test", Problems("fail")).records
        poses = [src.camera_pose(rec) for rec in records]
        names = [frame_name(rec.seq, rec.frame, src.dataset) for rec in records]
    if not records:
        raise DataError(f"{src.path}: scene {scene!r} has no test frame with a pose")
    q = torch.from_numpy(np.stack([p[0] for p in poses]))
    t = torch.from_numpy(np.stack([p[1] for p in poses]))
    if pose_source == "dslam":  # the RGB camera: world_from_depth @ depth_from_color
        q_dc, t_dc = matrix_to_pose(
            torch.linalg.inv(torch.tensor(COLOR_FROM_DEPTH, dtype=torch.float64))
        )
        q, t = compose_poses(q, t, q_dc.expand_as(q), t_dc.expand_as(t))
    return dict(zip(names, zip(q.tolist(), t.tolist())))
