"""Deployable models: ``hgloc export CHECKPOINT --out DIR``.

Writes into ``DIR``:

- ``model.pt2``: a ``torch.export`` program (``torch.export.load("model.pt2").module()``);
- ``model.onnx``: the same computation as ONNX (opset 18; needs the optional extra
  ``pip install 'hgloc[export]'``: onnx, onnxscript, onnxruntime);
- ``model.json``: what the model takes and returns, its conventions, the scene, the pose set
  it was trained on (``pose_source``), the preprocessing folded into it, and provenance.

Each file is recorded in the folder's record of what hgloc wrote (:mod:`hgloc.core.ownership`): a
rerun replaces its own files, and any other file of those names (a user's, one edited since,
one of an hgloc without the record) is refused before any work, every one named.

Each is the :class:`hgloc.deploy.model.DeployModel` of the checkpoint: it takes **uint8 RGB images
``(B, H, W, 3)``** exactly as the camera wrote them, at the size the scene was recorded at
(``H x W``; any batch size ``B``), and returns the camera-to-world pose **``q (B, 4)``**
(unit quaternion ``w, x, y, z`` with ``w >= 0``) and **``t (B, 3)``** (the camera centre in
world coordinates, metres), with ``hgloc localize``'s preprocessing inside the graph. So a
user needs neither hgloc nor the manifest, only torch (or onnxruntime). The ONNX graph
resizes with :class:`hgloc.deploy.model.ExactAAResize`, torch's uint8 kernel bit for bit, not
onnxruntime's ``Resize`` (which rounds differently); see :mod:`hgloc.deploy.model`, which also
says where the input size comes from (``--input-size HxW`` overrides it).
"""

from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass
from pathlib import Path

import torch

from hgloc import __version__
from hgloc.checkpoint import trained_pose_source
from hgloc.core.atomic import ensure_dir
from hgloc.core.errors import CheckpointError, HglocError
from hgloc.core.options import names, option, parse_size
from hgloc.core.ownership import check_owned, write_recorded
from hgloc.data.prepare.config import MAX_IMAGE_SIZE
from hgloc.deploy.model import DeployModel, build_deploy_model

__all__ = [
    "EXPORT_FORMATS",
    "ExportConfig",
    "export",
    "export_onnx",
    "export_program",
]

#: ``hgloc export --formats`` values.
EXPORT_FORMATS = ("pt2", "onnx")
#: The ONNX opset: 18 has ``Resize`` with ``antialias``.
OPSET = 18
_JSON_FORMAT = "hgloc-deployed-model"
_ONNX_KEY = "hgloc"
#: What the refusals call export's files.
_WHAT = "a file hgloc export wrote"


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
        """Make paths of ``checkpoint`` and ``out``, and check ``formats`` and ``input_size``.

        Raises:
            ValueError: an unknown or no format; an input size that is not two positive
                sides of at most :data:`~hgloc.data.prepare.config.MAX_IMAGE_SIZE` pixels.
        """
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
            if max(size) > MAX_IMAGE_SIZE:
                raise ValueError(
                    f"--input-size {size[0]}x{size[1]}: each side must be at most "
                    f"{MAX_IMAGE_SIZE} pixels (MAX_IMAGE_SIZE)"
                )
            fix(self, "input_size", size)


def _check_sizes(checkpoint, ckpt: dict, input_size, where: str) -> None:
    """Refuse a checkpoint whose ``image_size`` or input size (from ``where``) is absurd."""
    image_size = int(ckpt["image_size"])
    if not 1 <= image_size <= MAX_IMAGE_SIZE:
        raise CheckpointError(
            f"{checkpoint}: image_size {image_size} is outside 1 to {MAX_IMAGE_SIZE} pixels "
            "(a damaged or foreign checkpoint?)"
        )
    if max(input_size) > MAX_IMAGE_SIZE:
        raise CheckpointError(
            f"{where}: input size {input_size[0]}x{input_size[1]} exceeds {MAX_IMAGE_SIZE} "
            "pixels per side (pass --input-size HxW)"
        )


# -- files ---------------------------------------------------------------------------------


def _example(deploy: DeployModel, batch: int = 2) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (batch, *deploy.input_size, 3), dtype=torch.uint8, generator=g)


def export_program(deploy: DeployModel):
    """Return ``torch.export.export`` of ``deploy`` with a dynamic batch dimension.

    The weights are frozen (``requires_grad=False``) first, so the program's outputs are plain
    tensors for inference (no autograd graph, ``.numpy()`` works).

    Args:
        deploy: the model to export (its weights are frozen in place); the batch may be 1 to
            4096 images.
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

    Args:
        deploy: the model to export; the batch may be 1 to 4096 images.
        metadata: stored as JSON in the model's ``metadata_props`` under the key ``hgloc``
            (None: ``{}``).
    """
    import contextlib
    import io
    import warnings

    batch = torch.export.Dim("batch", min=1, max=4096)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), torch.no_grad():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            deploy,
            (_example(deploy),),
            dynamo=True,
            input_names=["image"],
            output_names=["q", "t"],
            opset_version=OPSET,
            verbose=False,
            dynamic_shapes={"image": {0: batch}},
        )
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


def _check_targets(config: ExportConfig, files: dict) -> None:
    """Refuse before any work: missing ONNX packages, a missing --out, files hgloc did not write."""
    if "onnx" in config.formats and not _onnx_available():
        raise HglocError(
            "ONNX export needs the onnx and onnxscript packages: pip install 'hgloc[export]' "
            "(or pass --formats pt2 for the torch.export program only)"
        )
    ensure_dir(config.out, "--out folder", create=False)
    check_owned([files["json"], *(files[f] for f in config.formats)], what=_WHAT)


def _exported(config: ExportConfig, deploy: DeployModel, ckpt: dict):
    """Return ``(program, proto)`` (None where not asked for), checked against ``deploy``."""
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
            deploy.model,
            deploy.input_size,
            int(ckpt["image_size"]),
            deploy.crop_size,
            ckpt["stats"]["mean"],
            ckpt["stats"]["std"],
            resize="exact",
        ).eval()
        proto = export_onnx(exact, {"scene": ckpt.get("scene"), "input": list(deploy.input_size)})
        if config.check and importlib.util.find_spec("onnxruntime") is not None:
            import onnxruntime as ort

            session = ort.InferenceSession(
                proto.SerializeToString(), providers=["CPUExecutionProvider"]
            )
            _check_close("model.onnx", session.run(None, {"image": example.numpy()}), ref)
    return program, proto


def export(config: ExportConfig) -> list[str]:
    """Write the deployable model files of ``config``; return lines saying what was written.

    Everything is built (and, with ``check``, compared with the checkpoint's own model on a
    random image: 1e-4 on q and t) before the first file is written.

    Args:
        config: the checkpoint, the output folder, the formats and the input size.

    Raises:
        HglocError: ONNX asked for without the ``onnx``/``onnxscript`` packages (checked before
            any work); no input size; an exported model that does not reproduce the
            checkpoint; output files that exist and that hgloc's record does not list
            unchanged (every one named).
        CheckpointError: a bad checkpoint.
    """
    out = config.out
    files = {"json": out / "model.json", "pt2": out / "model.pt2", "onnx": out / "model.onnx"}
    _check_targets(config, files)
    deploy, ckpt, where = build_deploy_model(config.checkpoint, config.input_size)
    _check_sizes(config.checkpoint, ckpt, deploy.input_size, where)
    program, proto = _exported(config, deploy, ckpt)
    info = _model_json(config, deploy, ckpt, where, __version__)
    ensure_dir(out, "--out folder")
    lines = []
    if program is not None:
        write_recorded(files["pt2"], lambda p: torch.export.save(program, p), what=_WHAT)
        lines.append(f"wrote {files['pt2']} (torch.export)")
    if proto is not None:
        import onnx

        write_recorded(files["onnx"], lambda p: onnx.save(proto, str(p)), what=_WHAT)
        lines.append(f"wrote {files['onnx']} (ONNX opset {OPSET})")
    text = json.dumps(info, indent=2) + "\n"
    write_recorded(files["json"], lambda p: p.write_text(text), what=_WHAT)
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
        # The pose set the labels came from (prepare --pose-source): which camera, which truth.
        "pose_source": trained_pose_source(ckpt),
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
        },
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
        },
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
