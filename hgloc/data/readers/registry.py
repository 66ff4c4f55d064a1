"""The dataset formats: one :class:`FormatDescriptor` per format, registered by its reader.

Each reader module ends with ``register_format(FormatDescriptor(...))``; everything that
depends on the format (``prepare --format``'s choices, detection and options, the frame
names of ``estimates.txt``, ``hgloc score --truth``'s raw folders, ``hgloc synth``'s layouts,
the paper's rows) asks the descriptor, never compares the format's name. The built-in readers
are imported (and so registered) by :mod:`hgloc.data.readers.formats`, which answers the
questions (``formats()``, ``get_format(name)``, ``FORMATS``); a plug-in format registers
from its own module::

    register_format(FormatDescriptor(name="mine", title="My data", what="...", open=open_mine))

This module imports no reader (the readers import it).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from hgloc.core.errors import DataError

__all__ = [
    "OPTIONS",
    "FormatDescriptor",
    "Selection",
    "open_collection",
    "register_format",
    "registered",
    "single_scene",
    "unregister_format",
]

#: ``prepare`` input options a format may take (:attr:`FormatDescriptor.options`).
OPTIONS = ("depth", "poses", "images", "test_list", "test_glob", "scale")


@dataclass(frozen=True)
class Selection:
    """What picks the scenes of a run besides the format (``prepare``'s input options)."""

    root: Path | None = None
    scenes: tuple[str, ...] | None = None
    poses: Path | None = None
    images: Path | None = None
    test_list: Path | None = None
    test_glob: str | None = None
    scale: float | None = None


@dataclass(frozen=True)
class FormatDescriptor:
    """Everything hgloc knows of one dataset format.

    Attributes:
        name: the ``--format`` value and the manifest's ``dataset``.
        title: the dataset's name in messages (``7-Scenes``).
        what: what detection looks for, in messages (``7-Scenes scenes (TrainSplit.txt/...)``).
        open: ``open(descriptor, selection, stack) -> [SceneSource]``: the selected scenes,
            each entered into the :class:`contextlib.ExitStack` (default
            :func:`open_collection`, for formats with ``find_scenes``/``open_scene``).
        markers: files a scene folder or archive ``<scene>.zip`` holds (any one marks it; the
            test split's file last); detection looks for them in ``--root`` and its entries.
        detect: ``detect(root) -> [what was found]`` for formats not found by ``markers``
            (an empty list: none).
        find_scenes: ``find_scenes(root) -> [scene names]``; open_scene:
            ``open_scene(root, name) -> SceneSource`` (formats holding many scenes).
        unit: what one scene is called (``scene``, ``room``); missing: what a ``--root``
            without any was expected to hold.
        order: where it is listed (``--format`` choices, messages); ties by registration.
        options: the ``prepare`` options it takes (names of :data:`OPTIONS`).
        has_depth: its frames have depth maps (``prepare --depth``, synth writes them).
        test_split: it defines its own test split (else ``--test-list``/``--test-glob``).
        intrinsics: its scenes carry their cameras (``SceneSource.intrinsics``).
        depth_camera: ``prepare --depth``'s default camera for it (``kinect``...).
        pgt: the visual-localization pGT files cover its scenes (``--pose-source dslam|sfm``).
        points3d: its scenes come with a triangulated point model (COLMAP's ``points3D``),
            which refinement can lift keypoints with when there is no depth.
        paper: the paper's data set (Table 1 rows, ``--beta paper``).
        truth: the pose sets a raw folder of it gives ``hgloc score --truth`` (empty: none).
        frame_name: ``frame_name(seq, frame) -> benchmark name``; None: 7-Scenes' names.
        require: ``require(what)`` checks an optional dependency before any work (raises
            :class:`~hgloc.core.errors.HglocError` saying what to install), or None.
        synth_zip: ``hgloc synth --zipped``'s container (``zip``, ``nested-zip``), or None.
        scene_folders: ``scene_folders(scene) -> folder parts`` of a synthesized scene
            (``apt1-kitchen`` -> ``(apt1, kitchen)``); None: ``(scene,)``.
    """

    name: str
    title: str
    what: str
    open: Callable = field(default=None, repr=False)  # type: ignore[assignment]
    markers: tuple[str, ...] = ()
    detect: Callable[[Path], list[str]] | None = field(default=None, repr=False)
    find_scenes: Callable | None = field(default=None, repr=False)
    open_scene: Callable | None = field(default=None, repr=False)
    unit: str = "scene"
    missing: str = ""
    order: int = 100
    options: frozenset[str] = frozenset()
    has_depth: bool = False
    test_split: bool = True
    intrinsics: bool = False
    depth_camera: str | None = None
    pgt: bool = False
    points3d: bool = False
    paper: bool = False
    truth: tuple[str, ...] = ()
    frame_name: Callable[[int, int], str] | None = field(default=None, repr=False)
    require: Callable[[str], object] | None = field(default=None, repr=False)
    synth_zip: str | None = None
    scene_folders: Callable[[str], tuple[str, ...]] | None = field(default=None, repr=False)

    def __post_init__(self):
        """Check the name and options, and default ``open`` to :func:`open_collection`.

        Raises:
            ValueError: a name that is not a plain word, an option not in :data:`OPTIONS`,
                or neither ``open`` nor both ``find_scenes`` and ``open_scene``.
        """
        if not self.name or not self.name.replace("-", "").replace("_", "").isalnum():
            raise ValueError(f"format name must be a plain word, got {self.name!r}")
        unknown = sorted(set(self.options) - set(OPTIONS))
        if unknown:
            raise ValueError(
                f"format {self.name!r}: unknown option(s) {', '.join(unknown)}: expected "
                f"names of {', '.join(OPTIONS)}"
            )
        object.__setattr__(self, "options", frozenset(self.options))
        if self.open is None:
            if self.find_scenes is None or self.open_scene is None:
                raise ValueError(f"format {self.name!r}: give open, or find_scenes and open_scene")
            object.__setattr__(self, "open", open_collection)


_REGISTRY: dict[str, tuple[int, FormatDescriptor]] = {}


def register_format(desc: FormatDescriptor, *, replace: bool = False) -> FormatDescriptor:
    """Register ``desc`` under ``desc.name``; return it.

    Args:
        desc: the format's descriptor.
        replace: replace a format registered under the same name; it keeps its place in
            registration order.

    Raises:
        ValueError: the name is taken (pass ``replace=True`` to replace it).
    """
    if desc.name in _REGISTRY and not replace:
        raise ValueError(f"format {desc.name!r} is already registered")
    index = _REGISTRY[desc.name][0] if desc.name in _REGISTRY else len(_REGISTRY)
    _REGISTRY[desc.name] = (index, desc)
    return desc


def unregister_format(name: str) -> None:
    """Remove format ``name`` (a plug-in's, in tests); unknown names are ignored.

    Args:
        name: the format's name (``FormatDescriptor.name``).
    """
    _REGISTRY.pop(name, None)


def registered() -> list[FormatDescriptor]:
    """Return every registered format, in listing order (``order``, then registration).

    Use :func:`hgloc.data.readers.formats.formats`, which imports the built-in readers first.
    """
    ranked = sorted(_REGISTRY.values(), key=lambda item: (item[1].order, item[0]))
    return [desc for _, desc in ranked]


def _names(found: list[str], scenes, root) -> list[str]:
    names = list(found) if scenes is None else list(dict.fromkeys(scenes))
    unknown = [s for s in names if s not in found]
    if unknown:
        raise DataError(
            f"scene(s) {', '.join(unknown)} not found in {root} (found: {', '.join(found)})"
        )
    return names


def open_collection(desc: FormatDescriptor, sel: Selection, stack: contextlib.ExitStack):
    """Open the selected scenes of a format holding many (``find_scenes``, ``open_scene``).

    The default ``FormatDescriptor.open``.

    Args:
        desc: the format, with ``find_scenes`` and ``open_scene``.
        sel: the input options: ``--root``, and ``--scenes`` (None: every scene found).
        stack: where each opened source is entered (closed with it).

    Returns:
        The opened sources, in the order of ``--scenes`` (or of ``find_scenes``).

    Raises:
        DataError: no ``--root``, no scene there, or a selected scene that is not there.
    """
    if sel.root is None:
        raise DataError(f"--format {desc.name} needs --root FOLDER")
    found = desc.find_scenes(sel.root)
    if not found:
        raise DataError(f"no {desc.title} {desc.unit} in {sel.root}: expected {desc.missing}")
    names = _names(found, sel.scenes, sel.root)
    return [stack.enter_context(desc.open_scene(sel.root, n)) for n in names]


def single_scene(scenes, fmt: str) -> str | None:
    """Return the one scene name of a single-scene format (or None).

    Args:
        scenes: ``--scenes``, None or empty when not given.
        fmt: the format's name, for the message.

    Raises:
        ValueError: more than one name.
    """
    if scenes and len(scenes) > 1:
        raise ValueError(f"--format {fmt} prepares one scene: give at most one --scenes name")
    return scenes[0] if scenes else None
