"""Fixtures: small 7-Scenes trees made in the tests (builders in ``scene_tree.py``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from tests.data.scene_tree import scene_files, write_folder, write_zip


@pytest.fixture(scope="session")
def chess_files() -> tuple[dict, dict]:
    return scene_files(seed=0)


@pytest.fixture
def folder_root(tmp_path, chess_files) -> Path:
    """A root with one extracted scene ``chess``."""
    write_folder(tmp_path / "src", "chess", chess_files[0])
    return tmp_path / "src"


@pytest.fixture
def zip_root(tmp_path, chess_files) -> Path:
    """A root with the official archive ``chess.zip`` (seq-03.zip deflated, others stored)."""
    write_zip(tmp_path / "zsrc", "chess", chess_files[0])
    return tmp_path / "zsrc"


@pytest.fixture(scope="session")
def prepared(tmp_path_factory, chess_files) -> Path:
    """``prepare`` output of the folder scene (read-only for tests), 3 frames per shard, depth."""
    base = tmp_path_factory.mktemp("prepared")
    write_folder(base / "src", "chess", chess_files[0])
    prepare(
        PrepareConfig(
            root=base / "src",
            out=base / "out",
            workers=0,
            frames_per_shard=3,
            depth=True,
            progress=False,
        )
    )
    return base / "out"
