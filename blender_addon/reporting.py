"""How an operator turns a user's mistake into a report: one decorator, one context manager.

Only two kinds of error are the user's to fix, and they become an ERROR report (the status bar in
the UI, a ``RuntimeError`` for scripts) and ``{'CANCELLED'}``: the core's ``OPDError`` and the
add-on's :class:`~.env.MissingDependencyError`. Everything else (``ValueError``, ``KeyError``, a
bare ``ImportError`` ...) is a bug in OPD and propagates with its traceback; catching it too would
show the user a message that fixes nothing and hide the bug from us.

No ``bpy`` here, so the rule is tested without Blender (tests/test_addon_reporting.py).
"""

from __future__ import annotations

import contextlib
import functools
from typing import Any, Callable, Iterator, Sequence, TypeVar

from . import env

Method = TypeVar("Method", bound=Callable[..., Any])


def reports_errors(method: Method) -> Method:
    """Decorate an operator's ``execute``, ``invoke`` or ``modal``: an ``OPDError`` or a missing
    dependency raised inside becomes ``self.report({'ERROR'}, message)`` and ``{'CANCELLED'}``."""

    def call(self: Any, *args: Any) -> Any:
        try:
            return method(self, *args)
        except env.MissingDependencyError as exc:  # first: it must not need the core
            error: Exception = exc
        except env.opd_error() as exc:
            error = exc
        self.report({"ERROR"}, str(error))
        return {"CANCELLED"}

    # Blender refuses to register a callback whose positional arguments are not exactly its own
    # ("function to have 2 args, found 1"), so the wrapper spells them out instead of *args
    wrapper: Callable[..., Any]
    if method.__code__.co_argcount == 2:
        def wrapper(self: Any, context: Any) -> Any:  # execute
            return call(self, context)
    else:
        def wrapper(self: Any, context: Any, event: Any) -> Any:  # invoke, modal
            return call(self, context, event)
    return functools.wraps(method)(wrapper)  # type: ignore[return-value]


@contextlib.contextmanager
def naming(names: Sequence[str]) -> Iterator[None]:
    """Make an ``OPDError`` raised inside name the objects ``names`` if it names none of them.

    The core names bodies where it knows them; the generator, for one, sees only arrays.
    """
    try:
        yield
    except env.opd_error() as exc:
        message = str(exc)
        if names and not any(name in message for name in names):
            exc.args = (f"{', '.join(names)}: {message}",) + exc.args[1:]
        raise
