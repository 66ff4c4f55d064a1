"""hgloc.core.registry: the one rule of the name-keyed plug-in registries."""

from __future__ import annotations

import pytest

from hgloc.core.registry import register


def test_register_puts_the_entry_and_returns_it():
    registry: dict = {}

    def entry():
        return "ran"

    assert register(registry, "launcher", "my-launcher_2", entry) is entry
    assert registry == {"my-launcher_2": entry}
    other = register(registry, "launcher", "my-launcher_2", lambda: "again", replace=True)
    assert registry["my-launcher_2"] is other


@pytest.mark.parametrize(
    ("name", "entry", "message"),
    [
        ("", print, r"launcher name '': lowercase letters"),
        ("Upper", print, r"launcher name 'Upper': lowercase letters"),
        ("a b", print, r"launcher name 'a b'"),
        ("taken", print, r"launcher 'taken' is registered already \(replace=True"),
        ("fresh", "not callable", r"launcher 'fresh': 'not callable' is not callable"),
    ],
)
def test_register_refuses_a_bad_name_a_taken_one_and_what_cannot_be_called(name, entry, message):
    registry = {"taken": print}
    with pytest.raises(ValueError, match=message):
        register(registry, "launcher", name, entry)
    assert registry == {"taken": print}  # nothing changed
