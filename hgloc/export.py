"""Deployable models: ``hgloc export CHECKPOINT --out DIR``.

Writes into ``DIR``:

- ``model.pt2``: a ``torch.export`` program (``torch.export.load("model.pt2").module()``);
- ``model.onnx``: the same computation as ONNX (opset 18; needs the optional extra
  ``pip install 'hgloc[export]'``: onnx, onnxscript, onnxruntime);
- ``model.json``: what the model takes and returns, its conventions, the scene, the
  preprocessing folded into it, and provenance.

Each takes **uint8 RGB images ``(B, H, W, 3)``** exactly as the camera wrote them, at the
size the scene was recorded at (``H x W``; any batch size ``B``), and returns the
camera-to-world pose **``q (B, 4)``** (unit quaternion ``w, x, y, z`` with ``w >= 0``) and
**``t (B, 3)``** (the camera centre in world coordinates, metres). Inside the graph, as
``hgloc localize`` does it: the antialiased bilinear rescale to the checkpoint's smaller
side (:func:`hgloc.data.augment.resize_smaller_side`: the same ATen op,
``_upsample_bilinear2d_aa`` on uint8), the centre crop, the scene's normalisation, the model,
and the canonical sign. So a user needs neither hgloc nor the manifest, only torch (or
onnxruntime).

The resize in ONNX. onnxruntime's antialiased ``Resize`` on uint8 rounds differently from
torch's (about 0.2% of the pixels off by one level, which moved an untrained model's ``t`` by
~2e-3), so the ONNX graph does not use it: it computes torch's uint8 kernel exactly
(:class:`ExactAAResize`: the kernel's int16 fixed-point weights as two matrix products in
float64, where every partial sum is an exact integer, then its rounding and clamping after
each pass). It is bit-identical to ``torch.nn.functional.interpolate(uint8, antialias=True)``
(tests check it on several sizes) and costs ~0.5 GFLOP (float64) per 640x480 image.

The input size is the scene's source image size: taken from the checkpoint when it records
``source_image_size``, else from the manifest of the data it was trained on
(``train_config.data/<scene>/manifest.json``), else ``--input-size HxW`` must be given (it
also overrides the recorded size, for a camera of another resolution).
"""

from __future__ import annotations

import importlib.util
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from hgloc.cliargs import names, option, parse_size
from hgloc.errors import HglocError

__all__ = [
    "EXPORT_FORMATS",
    "DeployModel",
    "ExportConfig",
    "ExactAAResize",
    "aa_resize_weights",
    "build_deploy_model",
    "export",
    "export_onnx",
    "export_program",
    "source_image_size",
]

#: ``hgloc export --formats`` values.
EXPORT_FORMATS = ("pt2", "onnx")
#: The ONNX opset: 18 has ``Resize`` with ``antialias``.
OPSET = 18
_JSON_FORMAT = "hgloc-deployed-model"
_ONNX_KEY = "hgloc"


@dataclass(frozen=True)
class ExportConfig:
    """``hgloc export``: a checkpoint as a ``torch.export`` program and an ONNX model."""

    checkpoint: Path = option(positional=True, help="hgloc checkpoint (final.pt, best.pt)")
    out: Path = option(help="output folder for model.pt2, model.onnx and model.json")
    input_size: tuple[int, int] | None = option(
        None,
        parse=parse_size,
        metavar="HxW",
        help="size (height x width) of the camera images the exported model takes (default: "
        "the source size recorded for the checkpoint's scene)",
    )
    formats: tuple[str, ...] = option(
        "pt2,onnx", parse=names, help="what to write: pt2, onnx, or pt2,onnx"
    )
    check: bool = option(
        True,
        help="skip the check that each exported model reproduces the checkpoint (1e-4) on a "
        "random image",
        flag="--no-check",
    )

    def __post_init__(self):
        fix = object.__setattr__
        fix(self, "checkpoint", Path(self.checkpoint))
        fix(self, "out", Path(self.out))
        formats = names(self.formats) if isinstance(self.formats, str) else list(self.formats)
        bad = [f for f in formats if f not in EXPORT_FORMATS]
        if bad or not formats:
            raise ValueError(
                f"unknown export format(s) {', '.join(bad) or '(none)'}: expected "
                f"{', '.join(EXPORT_FORMATS)}"
            )
        fix(self, "formats", tuple(dict.fromkeys(formats)))
        if self.input_size is not None:
            size = tuple(int(v) for v in self.input_size)
            if len(size) != 2 or min(size) < 1:
                raise ValueError(f"input_size must be (H, W) > 0, got {self.input_size!r}")
            fix(self, "input_size", size)


def aa_resize_weights(n_in: int, n_out: int) -> tuple[torch.Tensor, int]:
    """Return ``(W (n_out, n_in) float64, precision)``: torch's uint8 antialiased bilinear weights.

    As ATen's ``_compute_index_ranges_int16_weights`` (align_corners False, no scale factor):
    PIL's support and centring, the triangle filter, weights normalised in float64 then
    rounded to integers at the largest precision (bits) under which the largest fits int16.
    An output sample is ``clamp((W @ x + 2**(precision - 1)) >> precision, 0, 255)``.
    """
    import math

    scale = n_in / n_out
    support = scale if scale >= 1.0 else 1.0  # (interp_size 2) * 0.5, widened when downscaling
    max_interp = int(math.ceil(support)) * 2 + 1
    invscale = 1.0 / scale if scale >= 1.0 else 1.0
    rows, wt_max = [], 0.0
    for i in range(n_out):
        center = scale * (i + 0.5)
        xmin = max(int(center - support + 0.5), 0)
        xsize = min(max(min(int(center + support + 0.5), n_in) - xmin, 0), max_interp)
        ws = []
        for j in range(xsize):
            x = abs((j + xmin - center + 0.5) * invscale)
            ws.append(1.0 - x if x < 1.0 else 0.0)
        total = 0.0
        for v in ws:
            total += v
        if total != 0.0:
            ws = [v / total for v in ws]
            wt_max = max([wt_max, *ws])
        rows.append((xmin, ws))
    precision = 0
    while precision < 22 and int(0.5 + wt_max * (1 << (precision + 1))) < (1 << 15):
        precision += 1
    weights = torch.zeros(n_out, n_in, dtype=torch.float64)
    for i, (xmin, ws) in enumerate(rows):
        for j, v in enumerate(ws):
            v *= 1 << precision
            weights[i, xmin + j] = int(-0.5 + v) if v < 0 else int(0.5 + v)
    return weights, precision


class ExactAAResize(nn.Module):
    """torch's uint8 antialiased bilinear resize, bit for bit, as matrix products (for ONNX).

    Input ``(B, C, H, W)`` (uint8 values, any dtype); output float64 ``(B, C, h, w)`` holding
    the integers ``F.interpolate(x_uint8, (h, w), mode="bilinear", antialias=True)`` gives.
    The width pass runs first and is rounded to uint8 before the height pass, as ATen does.
    """

    def __init__(self, in_size, out_size):
        super().__init__()
        (H, W), (h, w) = tuple(in_size), tuple(out_size)
        self.passes = []
        if w != W:
            ww, pw = aa_resize_weights(W, w)
            self.register_buffer("w_t", ww.T.contiguous())
            self.passes.append(("w", float(2 ** (pw - 1)), float(2**pw)))
        if h != H:
            wh, ph = aa_resize_weights(H, h)
            self.register_buffer("h", wh)
            self.passes.append(("h", float(2 ** (ph - 1)), float(2**ph)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = x.to(torch.float64)
        for axis, half, one in self.passes:
            y = y @ self.w_t if axis == "w" else self.h @ y
            y = torch.floor((y + half) / one).clamp(0.0, 255.0)
        return y


class DeployModel(nn.Module):
    """uint8 camera images ``(B, H, W, 3)`` -> canonical ``q (B, 4)``, ``t (B, 3)``.

    The preprocessing of :func:`hgloc.localize.localize` (rescale to ``image_size`` with
    antialiased bilinear interpolation on uint8, centre crop, normalisation) followed by the
    model and the canonical sign ``w >= 0``, for one fixed input size. ``resize="aten"`` rescales
    with ATen's uint8 op (what localize runs); ``"exact"`` with :class:`ExactAAResize` (the
    same numbers, in operations ONNX runtimes compute exactly).
    """

    def __init__(
        self, model: nn.Module, input_size, image_size: int, crop_size, mean, std,
        resize: str = "aten",
    ):  # fmt: skip
        super().__init__()
        if resize not in ("aten", "exact"):
            raise ValueError(f"resize must be 'aten' or 'exact', got {resize!r}")
        from hgloc.data.augment import EvalAugment, smaller_side_size

        self.model = model.eval()
        self.input_size = tuple(int(v) for v in input_size)
        self.resized = smaller_side_size(*self.input_size, int(image_size))
        augment = EvalAugment(tuple(int(v) for v in crop_size), mean, std)
        self.crop_size = augment.crop_size
        # The corner EvalAugment crops at (kornia's CenterCrop), taken from it, not recomputed.
        src = augment.crop.forward_parameters((1, 3, *self.resized))["src"][0, 0]
        self.corner = (int(src[1]), int(src[0]))  # (y, x)
        self.normalize = augment.normalize
        self.resize = resize
        if resize == "exact" and self.resized != self.input_size:
            self.exact = ExactAAResize(self.input_size, self.resized)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = image.permute(0, 3, 1, 2).contiguous()
        if self.resized != self.input_size and self.resize == "exact":
            x = self.exact(x)
        elif self.resized != self.input_size:
            x = F.interpolate(
                x, size=self.resized, mode="bilinear", align_corners=False, antialias=True
            )
        y, x0 = self.corner
        h, w = self.crop_size
        x = x[:, :, y : y + h, x0 : x0 + w]
        # from_uint8 computes on x.float(): exact integers either way.
        q, t = self.model(self.normalize.from_uint8(x))
        q = q.float()
        q = q / q.norm(dim=-1, keepdim=True)
        q = torch.where(q[:, :1] < 0, -q, q)
        return q, t.float()


def source_image_size(ckpt: dict, path="checkpoint") -> tuple[tuple[int, int] | None, str]:
    """Return ``((H, W) or None, where it came from)``: the recorded source image size."""
    if ckpt.get("source_image_size"):
        return tuple(int(v) for v in ckpt["source_image_size"]), f"{path} (source_image_size)"
    data = (ckpt.get("train_config") or {}).get("data")
    scene = ckpt.get("scene")
    if data and scene:
        manifest = Path(data) / scene / "manifest.json"
        try:
            size = json.loads(manifest.read_text())["source_image_size"]
            return (int(size[0]), int(size[1])), str(manifest)
        except (OSError, ValueError, KeyError, TypeError, IndexError):
            return None, f"{manifest} (not readable)"
    return None, "nowhere (the checkpoint names no training data)"


def build_deploy_model(
    checkpoint, input_size=None, resize: str = "aten"
) -> tuple[DeployModel, dict, str]:
    """Return ``(DeployModel, checkpoint dict, where the input size came from)``.

    Raises:
        CheckpointError: a bad checkpoint.
        HglocError: no input size recorded and none given, or one ``localize`` would refuse.
    """
    from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
    from hgloc.localize import check_image

    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(ckpt, checkpoint)
    if input_size is not None:
        size, where = tuple(int(v) for v in input_size), "--input-size"
    else:
        size, where = source_image_size(ckpt, checkpoint)
        if size is None:
            raise HglocError(
                f"{checkpoint}: the source image size of scene {ckpt.get('scene')!r} is not "
                f"recorded (looked in the checkpoint and in {where}); pass --input-size HxW, "
                "the height x width of the camera's images (7-Scenes: 480x640)"
            )
    crop = tuple(int(v) for v in ckpt["crop_size"])
    problem = check_image(size[0], size[1], int(ckpt["image_size"]), crop)
    if problem is not None:
        raise HglocError(
            f"input size {size[0]}x{size[1]} (height x width, from {where}): {problem}"
        )
    deploy = DeployModel(
        model, size, int(ckpt["image_size"]), crop, ckpt["stats"]["mean"], ckpt["stats"]["std"],
        resize=resize,
    )  # fmt: skip
    return deploy.eval(), ckpt, where


# -- files ---------------------------------------------------------------------------------


def _is_our_json(path: Path) -> bool:
    try:
        return json.loads(Path(path).read_text()).get("format") == _JSON_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _is_pt2(path: Path) -> bool:
    """Whether ``path`` is a torch.export archive (a zip holding an ``archive_format`` record)."""
    try:
        with zipfile.ZipFile(path) as z:
            return any(n.endswith("archive_format") for n in z.namelist())
    except (OSError, zipfile.BadZipFile, ValueError):
        return False


def _is_our_onnx(path: Path) -> bool:
    try:
        import onnx

        proto = onnx.load(str(path), load_external_data=False)
    except Exception:  # not an ONNX file, or onnx missing
        return False
    return any(p.key == _ONNX_KEY for p in proto.metadata_props)


def _example(deploy: DeployModel, batch: int = 2) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (batch, *deploy.input_size, 3), dtype=torch.uint8, generator=g)


def export_program(deploy: DeployModel):
    """Return ``torch.export.export`` of ``deploy`` with a dynamic batch dimension.

    The weights are frozen (``requires_grad=False``) first, so the program's outputs are plain
    tensors for inference (no autograd graph, ``.numpy()`` works).
    """
    for param in deploy.parameters():
        param.requires_grad_(False)
    batch = torch.export.Dim("batch", min=1, max=4096)
    with torch.no_grad():
        return torch.export.export(
            deploy, (_example(deploy),), dynamic_shapes={"image": {0: batch}}
        )


def export_onnx(deploy: DeployModel, metadata: dict | None = None):
    """Return the ONNX ``ModelProto`` of ``deploy`` (opset :data:`OPSET`, dynamic batch).

    Build ``deploy`` with ``resize="exact"`` for a resize that matches torch's bit for bit.
    """
    import contextlib
    import io
    import warnings

    batch = torch.export.Dim("batch", min=1, max=4096)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), torch.no_grad():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            deploy, (_example(deploy),), dynamo=True, input_names=["image"],
            output_names=["q", "t"], opset_version=OPSET, verbose=False,
            dynamic_shapes={"image": {0: batch}},
        )  # fmt: skip
    proto = program.model_proto
    entry = proto.metadata_props.add()
    entry.key, entry.value = _ONNX_KEY, json.dumps(metadata or {})
    return proto


def _check_close(what: str, got, ref, atol: float = 1e-4) -> None:
    for name, a, b in zip(("q", "t"), got, ref):
        a, b = torch.as_tensor(a).float(), torch.as_tensor(b).float()
        diff = float((a - b).abs().max())
        if not diff <= atol:
            raise HglocError(
                f"{what}: the exported model's {name} differs from the checkpoint's by {diff:.3g} "
                f"(> {atol:g}) on a random image; nothing was written"
            )


def _onnx_available() -> bool:
    return all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxscript"))


def export(config: ExportConfig) -> list[str]:
    """Write the deployable model files of ``config``; return lines saying what was written.

    Everything is built (and, with ``check``, compared with the checkpoint's own model on a
    random image: 1e-4 on q and t) before the first file is written.

    Raises:
        HglocError: ONNX asked for without the ``onnx``/``onnxscript`` packages (checked before
            any work); no input size; an exported model that does not reproduce the
            checkpoint; an output file that exists and is not one hgloc exported.
        CheckpointError: a bad checkpoint.
    """
    from hgloc import __version__
    from hgloc.utils import atomic_write, check_replaceable, ensure_dir

    out = config.out
    if "onnx" in config.formats and not _onnx_available():
        raise HglocError(
            "ONNX export needs the onnx and onnxscript packages: pip install 'hgloc[export]' "
            "(or pass --formats pt2 for the torch.export program only)"
        )
    files = {"json": out / "model.json", "pt2": out / "model.pt2", "onnx": out / "model.onnx"}
    ensure_dir(out, "--out folder", create=False)
    check_replaceable(files["json"], _is_our_json, "a model.json written by hgloc export")
    if "pt2" in config.formats:
        check_replaceable(files["pt2"], _is_pt2, "a torch.export program")
    if "onnx" in config.formats:
        check_replaceable(files["onnx"], _is_our_onnx, "an ONNX model written by hgloc export")
    deploy, ckpt, where = build_deploy_model(config.checkpoint, config.input_size)
    example = _example(deploy)
    with torch.no_grad():
        ref = deploy(example)
    program = proto = None
    if "pt2" in config.formats:
        program = export_program(deploy)
        if config.check:
            with torch.no_grad():
                _check_close("model.pt2", program.module()(example), ref)
    if "onnx" in config.formats:
        exact = DeployModel(
            deploy.model, deploy.input_size, int(ckpt["image_size"]), deploy.crop_size,
            ckpt["stats"]["mean"], ckpt["stats"]["std"], resize="exact",
        ).eval()  # fmt: skip
        proto = export_onnx(exact, {"scene": ckpt.get("scene"), "input": list(deploy.input_size)})
        if config.check and importlib.util.find_spec("onnxruntime") is not None:
            import onnxruntime as ort

            session = ort.InferenceSession(
                proto.SerializeToString(), providers=["CPUExecutionProvider"]
            )
            _check_close("model.onnx", session.run(None, {"image": example.numpy()}), ref)
    info = _model_json(config, deploy, ckpt, where, __version__)
    ensure_dir(out, "--out folder")
    lines = []
    if program is not None:
        atomic_write(files["pt2"], lambda p: torch.export.save(program, p), is_ours=_is_pt2,
                     what="a torch.export program")  # fmt: skip
        lines.append(f"wrote {files['pt2']} (torch.export)")
    if proto is not None:
        import onnx

        atomic_write(files["onnx"], lambda p: onnx.save(proto, str(p)), is_ours=_is_our_onnx,
                     what="an ONNX model written by hgloc export")  # fmt: skip
        lines.append(f"wrote {files['onnx']} (ONNX opset {OPSET})")
    text = json.dumps(info, indent=2) + "\n"
    atomic_write(files["json"], lambda p: p.write_text(text), is_ours=_is_our_json,
                 what="a model.json written by hgloc export")  # fmt: skip
    h, w = deploy.input_size
    lines.append(f"wrote {files['json']} (input uint8 (B, {h}, {w}, 3) RGB; outputs q, t)")
    return lines


def _model_json(
    config: ExportConfig, deploy: DeployModel, ckpt: dict, where: str, version: str
) -> dict:
    h, w = deploy.input_size
    return {
        "format": _JSON_FORMAT,
        "version": 1,
        "scene": ckpt.get("scene"),
        "input": {
            "name": "image",
            "dtype": "uint8",
            "shape": ["batch", h, w, 3],
            "layout": "(batch, height, width, RGB): the camera's images as decoded, 0..255",
            "height": h,
            "width": w,
            "size_from": where,
        },
        "outputs": {
            "q": {
                "shape": ["batch", 4],
                "dtype": "float32",
                "meaning": "camera-to-world rotation, unit quaternion (w, x, y, z), w >= 0",
            },
            "t": {
                "shape": ["batch", 3],
                "dtype": "float32",
                "meaning": "camera centre in world coordinates, metres",
            },
        },  # fmt: skip
        "conventions": (
            "Poses are camera-to-world (x_world = R(q) x_cam + t) in the scene's world frame; "
            "camera axes are OpenCV's (x right, y down, z forward); quaternions are "
            "(w, x, y, z), Hamilton, w >= 0. See hgloc docs/conventions.md."
        ),
        "preprocessing_inside": {
            "resize": {
                "to": list(deploy.resized),
                "method": "bilinear, antialiased, on uint8 "
                "(torch.nn.functional.interpolate(antialias=True), as hgloc localize)",
            },
            "center_crop": {"size": list(deploy.crop_size), "top_left": list(deploy.corner)},
            "normalize": {
                "mean": list(ckpt["stats"]["mean"]),
                "std": list(ckpt["stats"]["std"]),
                "scale": "0..1 (pixel / 255)",
            },
        },  # fmt: skip
        "files": {f: f"model.{f}" for f in config.formats},
        "usage": {
            "pt2": "torch.export.load('model.pt2').module()(images_uint8_BHW3) -> (q, t)",
            "onnx": "onnxruntime.InferenceSession('model.onnx').run(None, {'image': images})",
        },
        "model": ckpt["model_config"],
        "checkpoint": str(config.checkpoint),
        "checkpoint_epoch": ckpt.get("epoch"),
        "selected_on": ckpt.get("selected_on"),
        "hgloc_version": version,
        "torch_version": str(torch.__version__),
        "onnx_opset": OPSET if "onnx" in config.formats else None,
    }
