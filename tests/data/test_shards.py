"""ShardDataset: indexing, in-memory equality, DataLoader workers, validation of bad files."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from hgloc.core.errors import DataError
from hgloc.data.prepare.schema import list_prepared_scenes, load_manifest
from hgloc.data.shards import ShardDataset
from tests.data.scene_tree import FRAMES

N_TRAIN = len(FRAMES[1]) + len(FRAMES[2])


@pytest.fixture
def copy(prepared, tmp_path):
    """A writable copy of the prepared output."""
    shutil.copytree(prepared, tmp_path / "out")
    return tmp_path / "out"


def test_len_index_and_attributes(prepared):
    ds = ShardDataset(prepared, "chess", "train")
    m = load_manifest(prepared, "chess")
    assert len(ds) == N_TRAIN and ds.scene == "chess" and ds.split == "train"
    assert ds.mean == tuple(m["mean"]) and ds.std == tuple(m["std"]) and ds.image_size == (256, 341)
    s = ds[4]
    assert s["image"].shape == (3, 256, 341) and s["image"].dtype == torch.uint8
    assert s["q"].dtype == torch.float32 and s["q"].shape == (4,) and s["t"].shape == (3,)
    assert (s["seq"], s["frame"]) == (2, 5)  # 4 frames in seq-01, then seq-02 starts at 5
    with h5py.File(prepared / "chess" / "train-00001.h5") as f:
        np.testing.assert_array_equal(s["image"].permute(1, 2, 0).numpy(), f["images"][1])
        np.testing.assert_array_equal(s["q"].numpy(), f["q"][1])
    assert ds[-1]["frame"] == FRAMES[2][-1]
    with pytest.raises(IndexError):
        ds[N_TRAIN]


def test_poses_without_images(prepared):
    ds = ShardDataset(prepared, "chess", "test")
    q, t = ds.poses()
    assert q.shape == (3, 4) and t.shape == (3, 3)
    torch.testing.assert_close(q[2], ds[2]["q"])
    torch.testing.assert_close(t[0], ds[0]["t"])


def test_in_memory_equals_lazy(prepared):
    lazy = ShardDataset(prepared, "chess", "train")
    mem = ShardDataset(prepared, "chess", "train", in_memory=True)
    assert mem.images.is_contiguous() and mem.images.shape == (N_TRAIN, 256, 341, 3)
    for i in range(len(lazy)):
        a, b = lazy[i], mem[i]
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["q"], b["q"])
        assert a["frame"] == b["frame"]


def test_dataloader_two_workers(prepared):
    ds = ShardDataset(prepared, "chess", "train")
    ds[0]  # a handle open in the parent must not leak into the workers
    loader = DataLoader(ds, batch_size=3, num_workers=2, shuffle=False)
    batches = list(loader)
    images = torch.cat([b["image"] for b in batches])
    assert images.shape == (N_TRAIN, 3, 256, 341)
    assert torch.equal(images[5], ds[5]["image"])
    assert torch.cat([b["frame"] for b in batches]).tolist() == [
        f for s in (1, 2) for f in FRAMES[s]
    ]


def test_list_prepared_scenes(prepared, tmp_path):
    assert list_prepared_scenes(prepared) == ["chess"]
    assert list_prepared_scenes(tmp_path / "none") == []


def test_missing_manifest_scene_and_split(copy):
    with pytest.raises(DataError, match="not prepared"):
        ShardDataset(copy, "fire", "train")
    with pytest.raises(DataError, match="no split 'val'"):
        ShardDataset(copy, "chess", "val")
    (copy / "chess" / "test-00000.h5").unlink()
    with pytest.raises(DataError, match="missing shard .*test-00000.h5"):
        ShardDataset(copy, "chess", "test")


def test_bad_manifest(copy):
    path = copy / "chess" / "manifest.json"
    m = json.loads(path.read_text())
    path.write_text(json.dumps({**m, "schema_version": 99}))
    with pytest.raises(DataError, match="schema_version 99"):
        load_manifest(copy, "chess")
    path.write_text("{not json")
    with pytest.raises(DataError, match="manifest.json"):
        load_manifest(copy, "chess")


def test_foreign_or_bad_h5(copy):
    shard = copy / "chess" / "test-00000.h5"
    shard.write_bytes(b"not hdf5")
    with pytest.raises(DataError, match="test-00000.h5.*not a readable HDF5"):
        ShardDataset(copy, "chess", "test")
    with h5py.File(shard, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(DataError, match="test-00000.h5: not an hgloc shard"):
        ShardDataset(copy, "chess", "test")
    with h5py.File(shard, "w") as f:
        f.attrs["schema_version"] = 1
        f["images"] = np.zeros((3, 256, 341, 3), np.uint8)
        f["q"] = np.zeros((3, 4), np.float64)
    with pytest.raises(DataError, match="dataset 'q' has dtype float64"):
        ShardDataset(copy, "chess", "test")


def test_schema_1_shards_still_read_as_one_pose_set(copy):
    # A scene prepared before pose sets: schema_version 1, no poses/ group, no pose_sources.
    new = ShardDataset(copy, "chess", "test")
    path = copy / "chess" / "manifest.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "schema_version": 1}))
    for shard in (copy / "chess").glob("*.h5"):
        with h5py.File(shard, "r+") as f:
            f.attrs["schema_version"] = 1
    old = ShardDataset(copy, "chess", "test", pose_source="original")
    assert old.pose_source == "original" and torch.equal(old.poses()[1], new.poses()[1])
    with pytest.raises(DataError, match=r"no pose set 'sfm' \(has: original"):
        ShardDataset(copy, "chess", "test", pose_source="sfm")
    with h5py.File(next((copy / "chess").glob("test-*.h5")), "r+") as f:
        f.attrs["schema_version"] = 3
    with pytest.raises(DataError, match="shard schema_version 3, this hgloc reads 1, 2"):
        ShardDataset(copy, "chess", "test")


def test_a_truncated_shard_is_called_damaged_with_the_prepare_command(copy):
    shard = copy / "chess" / "test-00000.h5"
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError) as err:
        ShardDataset(copy, "chess", "test")
    msg = str(err.value)
    assert msg.startswith(f"{shard}: damaged shard (cut short") and "not an hgloc" not in msg
    where = load_manifest(copy, "chess")["source"]["path"]
    assert msg.endswith(
        f"remove it and rebuild it with `hgloc prepare --root {where} --out "
        f"{copy}` and the options its manifest's `options` records"
    )


def test_a_manifest_naming_a_file_outside_its_folder_opens_nothing(copy, tmp_path):
    outside = tmp_path / "outside.h5"
    shutil.copy(copy / "chess" / "test-00000.h5", outside)  # a real shard: it would be read
    path = copy / "chess" / "manifest.json"
    m = json.loads(path.read_text())
    m["splits"]["test"]["shards"][0]["file"] = "../../outside.h5"
    path.write_text(json.dumps(m))
    with pytest.raises(
        DataError,
        match=r"manifest.json: splits.test.shards\[0\].file: "
        "'../../outside.h5' is not a shard file name",
    ):
        ShardDataset(copy, "chess", "test")
