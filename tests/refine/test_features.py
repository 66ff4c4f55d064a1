"""Local features: SIFT on a textured image, matching, DISK + LightGlue only from files."""

from __future__ import annotations

import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.refine import features as features_module
from hgloc.refine.features import FeatureExtractor, hub_weight_paths


def _texture(h=96, w=128, seed=0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    small = torch.rand(3, h // 8, w // 8, generator=g)
    img = torch.nn.functional.interpolate(
        small[None], size=(h, w), mode="bicubic", align_corners=False
    )[0]
    return (img.clamp(0, 1) * 255).round().to(torch.uint8)


def test_sift_gives_at_most_max_keypoints_inside_the_image():
    f = FeatureExtractor("sift", max_keypoints=50).extract(_texture())
    n = len(f["keypoints"])
    assert 10 <= n <= 50 and f["descriptors"].shape == (n, 128) and (f["scores"] > 0).all()
    assert (
        (f["keypoints"] >= 0).all()
        and (f["keypoints"][:, 0] <= 127).all()
        and (f["keypoints"][:, 1] <= 95).all()
    )


def test_matching_a_shifted_image_finds_the_shift(device):
    img = _texture()
    shifted = torch.roll(img, shifts=(0, 5), dims=(1, 2))
    ex = FeatureExtractor("sift", max_keypoints=200, device=device)
    a, b = ex.extract(img), ex.extract(shifted)
    pairs = ex.match(a, b, (96, 128))
    assert len(pairs) >= 10
    d = b["keypoints"][pairs[:, 1]] - a["keypoints"][pairs[:, 0]]
    inside = a["keypoints"][pairs[:, 0], 0] < 115  # away from the wrapped columns
    assert torch.allclose(d[inside].median(0).values, torch.tensor([5.0, 0.0]), atol=0.5)
    assert len(ex.match(a, b, (96, 128), ratio=0.3)) < len(pairs)
    # Computed on the device, handed back on the CPU (the cache, PnP).
    assert {t.device.type for t in (*a.values(), pairs)} == {"cpu"}


def test_a_cpu_extractor_given_as_a_device_is_the_default_one():
    img = _texture()
    here, default = FeatureExtractor(device=torch.device("cpu")), FeatureExtractor()
    assert here.device == default.device == torch.device("cpu")
    a, b = here.extract(img), default.extract(img)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_disk_without_weights_names_where_to_put_them(tmp_path, monkeypatch):
    monkeypatch.setattr(features_module.torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    assert hub_weight_paths()["disk"] == tmp_path / "hub" / "checkpoints" / "depth-save.pth"
    with pytest.raises(
        DataError, match=r"never downloads.*depth-save\.pth.*disk_lightglue_v0-1_arxiv-pth"
    ):
        FeatureExtractor("disk")


def test_disk_and_lightglue_load_from_given_files(tmp_path, monkeypatch):
    import kornia.feature as KF

    monkeypatch.setattr(features_module.torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    torch.manual_seed(0)
    torch.save({"extractor": KF.DISK().state_dict()}, tmp_path / "disk.pth")
    torch.save(KF.LightGlue(None, input_dim=128).state_dict(), tmp_path / "glue.pth")
    (tmp_path / "junk.pth").write_bytes(b"not torch")
    with pytest.raises(DataError, match="junk.pth: not a torch weights file"):
        FeatureExtractor(
            "disk", weights={"disk": tmp_path / "junk.pth", "lightglue": tmp_path / "glue.pth"}
        )
    with pytest.raises(DataError, match="glue.pth: not DISK weights"):
        FeatureExtractor(
            "disk", weights={"disk": tmp_path / "glue.pth", "lightglue": tmp_path / "glue.pth"}
        )
    ex = FeatureExtractor(
        "disk",
        max_keypoints=64,
        weights={"disk": tmp_path / "disk.pth", "lightglue": tmp_path / "glue.pth"},
    )
    f = ex.extract(_texture(64, 64))
    assert f["keypoints"].shape[1] == 2 and f["descriptors"].shape[1] == 128
    pairs = ex.match(f, f, (64, 64))
    assert pairs.ndim == 2 and pairs.shape[1] == 2


def test_unknown_kind_and_weights_keys_are_refused():
    with pytest.raises(ValueError, match="features must be one of"):
        FeatureExtractor("orb")
    with pytest.raises(ValueError, match="weights keys"):
        FeatureExtractor("disk", weights={"superpoint": "x"})


def test_a_registered_backend_is_a_features_choice_and_runs_in_the_extractor():
    from hgloc.refine.features import FEATURES, SiftBackend, register_features

    calls = []

    class Counting(SiftBackend):
        detector = "counting-sift"

        def extract(self, x):
            calls.append(tuple(x.shape))
            return super().extract(x)

    try:
        register_features("counting", Counting)
        ex = FeatureExtractor("counting", max_keypoints=50)
        assert ex.detector == "counting-sift"  # what its cache records
        f = ex.extract(_texture())
        assert calls == [(1, 3, 96, 128)] and len(f["keypoints"]) > 0
        with pytest.raises(ValueError, match="registered already"):
            register_features("counting", Counting)
        with pytest.raises(ValueError, match="lowercase letters"):
            register_features("Not Valid", Counting)
    finally:
        FEATURES.pop("counting", None)
    with pytest.raises(ValueError, match=r"features must be one of \('sift', 'disk'\), got 'x'"):
        FeatureExtractor("x")
