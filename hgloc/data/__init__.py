"""Data: dataset readers, shard preparation, the shard dataset and kornia augmentation.

Names are resolved lazily so that importing one submodule does not pull in h5py or torchvision.
"""

from __future__ import annotations

from hgloc.core.lazy import lazy_exports

_EXPORTS = {
    "ShardDataset": "hgloc.data.shards",
    "load_manifest": "hgloc.data.prepare.schema",
    "list_prepared_scenes": "hgloc.data.prepare.schema",
    "find_scenes": "hgloc.data.readers.sevenscenes",
    "open_scene": "hgloc.data.readers.sevenscenes",
    "resize_smaller_side": "hgloc.data.augment",
    "decode_color": "hgloc.data.images",
    "decode_depth": "hgloc.data.images",
    "prepare": "hgloc.data.prepare.pipeline",
    "PrepareConfig": "hgloc.data.prepare.config",
    "default_beta_from_poses": "hgloc.data.prepare.stats",
    "FORMATS": "hgloc.data.readers.formats",
    "detect_format": "hgloc.data.readers.formats",
    "TrainAugment": "hgloc.data.augment",
    "EvalTransform": "hgloc.data.augment",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
