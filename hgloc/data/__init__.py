"""Data: dataset readers, shard preparation, the shard dataset and kornia augmentation.

Names are resolved lazily so that importing one submodule does not pull in h5py or torchvision.
"""

from __future__ import annotations

from hgloc.lazy import lazy_exports

_EXPORTS = {
    "ShardDataset": "hgloc.data.shards",
    "load_manifest": "hgloc.data.shards",
    "list_prepared_scenes": "hgloc.data.shards",
    "find_scenes": "hgloc.data.sevenscenes",
    "open_scene": "hgloc.data.sevenscenes",
    "resize_smaller_side": "hgloc.data.augment",
    "decode_color": "hgloc.data.images",
    "decode_depth": "hgloc.data.images",
    "prepare": "hgloc.data.prepare",
    "run_prepare": "hgloc.data.prepare",
    "PrepareConfig": "hgloc.data.options",
    "default_beta_from_poses": "hgloc.data.stats",
    "FORMATS": "hgloc.data.formats",
    "detect_format": "hgloc.data.formats",
    "TrainAugment": "hgloc.data.augment",
    "EvalAugment": "hgloc.data.augment",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
