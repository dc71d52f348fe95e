"""Object and body names as file names that mean the same on every machine.

Imports nothing heavy (no numpy): the Blender add-on names its point-cache files with it.
"""

from __future__ import annotations

import re

#: Runs of characters outside the portable set, each replaced by one "_".
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
#: Windows device names: reserved with any extension ("CON.pc2" is the console, not a file).
_RESERVED = frozenset({"CON", "PRN", "AUX", "NUL"} | {f"{d}{i}" for d in ("COM", "LPT") for i in range(1, 10)})


def safe_file_name(name: str) -> str:
    """``name`` as a portable file name without extension: ``Suzanne.001`` stays, ``a/b c`` → ``a_b_c``.

    The stricter of the two rules OPD had (the add-on's, not the bake driver's, which kept spaces
    and non-ASCII letters), because these names end up in paths that travel: a PC2 file next to a
    .blend that stores ``//opd_cache/<name>.pc2``, bake folders copied between machines and read
    by other tools and render-farm scripts.

    - Only ASCII letters, digits, ``.``, ``_`` and ``-`` are kept; every other run of characters
      becomes one ``_``. Windows forbids ``<>:"/\\|?*`` and control characters; macOS stores
      "é" decomposed while Linux and Windows keep it composed, so a non-ASCII name written on one
      may not be found on the other; spaces break unquoted shell scripts.
    - Leading and trailing dots and underscores go (a leading dot hides a file on Unix).
    - A Windows device name (``CON``, ``NUL``, ``COM1`` ... before the first dot, any case) gets a
      leading ``_``, which no other name can produce.
    - Nothing left gives ``object``.

    Different names can give the same file name (``a b`` and ``a_b``, or two names in another
    script); code that writes several files must check for that.
    """
    cleaned = _UNSAFE.sub("_", name).strip("._")
    if not cleaned:
        return "object"
    if cleaned.split(".", 1)[0].upper() in _RESERVED:
        return "_" + cleaned
    return cleaned


def unique_file_names(names: list[str]) -> list[str]:
    """:func:`safe_file_name` of each of ``names``, made unique without regard to case (file
    systems on Windows and macOS ignore it): a later name that would repeat an earlier one
    gets ``-2``, ``-3``, ... (``Ball A`` and ``Ball_A`` give ``Ball_A`` and ``Ball_A-2``)."""
    taken: set[str] = set()
    out = []
    for name in names:
        base = safe_file_name(name)
        candidate, k = base, 1
        while candidate.lower() in taken:
            k += 1
            candidate = f"{base}-{k}"
        taken.add(candidate.lower())
        out.append(candidate)
    return out
