"""The exception hierarchy: what each class is, and the exit code the CLI gives it."""

from __future__ import annotations

import pytest

from hgloc.core import errors
from hgloc.core.errors import (
    CheckpointError,
    DataError,
    DiskFullError,
    DivergenceError,
    FolderBusyError,
    HglocError,
    Preempted,
    WriteError,
)


@pytest.mark.parametrize(
    ("cls", "code"),
    [
        (HglocError, 1),
        (DataError, 1),
        (CheckpointError, 1),
        (DiskFullError, 1),
        (FolderBusyError, 1),
        (DivergenceError, 3),
        (Preempted, 75),
    ],
)
def test_exit_codes(cls, code):
    assert cls.exit_code == code
    assert cls("x").exit_code == code


def test_every_error_is_an_hgloc_error():
    classes = [v for v in vars(errors).values() if isinstance(v, type) and issubclass(v, Exception)]
    assert set(classes) == {
        HglocError,
        DataError,
        CheckpointError,
        DivergenceError,
        DiskFullError,
        FolderBusyError,
        Preempted,
        WriteError,
    }
    for cls in classes:
        assert issubclass(cls, HglocError)


def test_data_and_checkpoint_errors_are_value_errors():
    """Callers that catch ValueError (argument checks) also catch bad input data."""
    for cls in (DataError, CheckpointError):
        assert issubclass(cls, ValueError)
        with pytest.raises(ValueError, match="^bad file x$"):
            raise cls("bad file x")
    for cls in (DivergenceError, DiskFullError, FolderBusyError, Preempted):
        assert not issubclass(cls, ValueError)


def test_message_is_kept():
    err = Preempted("hgloc train --resume ...")
    assert str(err) == "hgloc train --resume ..."
