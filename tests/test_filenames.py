"""Object and body names as portable file names (opd_core.filenames)."""

from __future__ import annotations

import pytest

from opd_core.filenames import safe_file_name

PORTABLE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")


@pytest.mark.parametrize("name,expected", [
    ("Suzanne", "Suzanne"),
    ("Suzanne.001", "Suzanne.001"),            # Blender's duplicate suffix stays readable
    ("bunny_drop-2", "bunny_drop-2"),
    ("a/b c", "a_b_c"),                        # one "_" per run of unsafe characters
    ('x<>:"/\\|?*y', "x_y"),                   # everything Windows forbids
    ("tab\there\x00", "tab_here"),              # control characters, NUL
    ("Würfel", "W_rfel"),                       # non-ASCII: composed on Linux, decomposed on macOS
    ("立方体", "object"),                       # nothing portable left
    (".hidden", "hidden"),                     # a leading dot would hide the file on Unix
    ("trailing. ", "trailing"),
    ("...", "object"),
    ("", "object"),
    ("CON", "_CON"),                           # Windows device names, with or without extension
    ("nul.001", "_nul.001"),
    ("Com1", "_Com1"),
    ("CONSOLE", "CONSOLE"),                    # only the exact device names
    ("COM0", "COM0"),
])
def test_safe_file_name(name, expected):
    assert safe_file_name(name) == expected


@pytest.mark.parametrize("name", ["Suzanne", "a/b c", "Würfel", "CON", " x ", "..a..", "ПРИВЕТ мир", "e\u0301", "_"])
def test_safe_file_names_are_portable_and_a_second_pass_changes_nothing(name):
    out = safe_file_name(name)
    assert out and all(c in PORTABLE for c in out), out
    assert not out.startswith(".") and not out.endswith((".", "_")), out
    assert safe_file_name(out) == out


def test_unique_file_names_tell_apart_names_that_meet():
    from opd_core.filenames import unique_file_names

    names = ["Ball A", "Ball_A", "ball_a", "立方体", "球体", "Ball_A-2"]
    out = unique_file_names(names)
    assert out == ["Ball_A", "Ball_A-2", "ball_a-3", "object", "object-2", "Ball_A-2-2"]
    assert len({o.lower() for o in out}) == len(out)
    assert unique_file_names(["bunny"]) == ["bunny"]
