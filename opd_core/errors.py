"""The one error family OPD raises for users' mistakes.

Every message names the input, the bad value and the fix, e.g.::

    max_radius = -1.0 must be > 0 (metres); pass a positive radius or leave it unset
    to derive one from the mesh size

The command line turns an :class:`OPDError` into ``error: <message>`` and exit status 2
(3 for :class:`StabilityError`); the Blender add-on turns it into a report. Anything that is
*not* an ``OPDError`` is a bug in OPD and is allowed to show a traceback.
"""

from __future__ import annotations


class OPDError(Exception):
    """A user's mistake or an unusable input, with a message that says how to fix it."""


class InputError(OPDError):
    """Bad geometry or a bad parameter value (NaN coordinates, no faces, negative size...)."""


class FileFormatError(OPDError):
    """A file that cannot be read: missing, truncated, of the wrong kind or inconsistent."""


class BakeCancelled(OPDError):
    """The user cancelled a bake; the output is left as it was before the bake."""


class StabilityError(OPDError):
    """The stability guard stopped a simulation (NaN, Inf or runaway speed).

    Attributes
    ----------
    frame : int
        Frame at which the guard fired; frames before it are valid.
    body : int
        Body index of the offending particle (-1 if unknown).
    particle : int
        Index of the offending particle (-1 if unknown).
    """

    def __init__(self, message: str, frame: int = -1, body: int = -1, particle: int = -1):
        super().__init__(message)
        self.frame = frame
        self.body = body
        self.particle = particle
