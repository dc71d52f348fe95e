"""Bake checkpoints: the solver state after frame k and the lengths of every output stream.

A checkpoint lives in the bake's work folder (``OUTDIR/.opd_bake/``) as two files:

- ``state-<k>.npz``: the :class:`~opd_core.solver.State` after ``k`` baked frames
  (``State.save``);
- ``checkpoint.json``: ``{"fingerprint", "frames_done", "state", "streams": {name: bytes}}``,
  written last, atomically (temporary name + rename). It is the commit record: a checkpoint exists
  only once its json names a complete state file, so a crash while saving leaves the previous
  checkpoint intact.

Resuming truncates every stream to the recorded length and continues from the saved state, so a
resumed bake writes the same bytes as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import FileFormatError

CHECKPOINT_JSON = "checkpoint.json"
FORMAT = 1


@dataclass(frozen=True)
class Checkpoint:
    """A committed checkpoint (see module docstring)."""

    frames_done: int
    state_path: Path
    streams: dict[str, int]
    extra: dict[str, Any]


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_checkpoint(
    work_dir: Path,
    fingerprint: str,
    frames_done: int,
    state: Any,
    streams: dict[str, int],
    extra: dict[str, Any] | None = None,
) -> Checkpoint:
    """Save ``state`` and commit a checkpoint after ``frames_done`` frames."""
    work_dir = Path(work_dir)
    old = _read_json(work_dir)
    state_path = work_dir / f"state-{frames_done:07d}.npz"
    saved = state.save(state_path)
    if saved is not None and Path(saved) != state_path and Path(saved).exists():
        state_path = Path(saved)
    record: dict[str, Any] = {
        "format": FORMAT,
        "fingerprint": fingerprint,
        "frames_done": int(frames_done),
        "state": state_path.name,
        "streams": {k: int(v) for k, v in streams.items()},
        "extra": extra or {},
    }
    _atomic_write_text(work_dir / CHECKPOINT_JSON, json.dumps(record, indent=1, sort_keys=True))
    if old and old.get("state") and old["state"] != state_path.name:
        try:
            os.unlink(work_dir / old["state"])
        except FileNotFoundError:
            pass
    return Checkpoint(int(frames_done), state_path, record["streams"], record["extra"])


def _read_json(work_dir: Path) -> dict[str, Any] | None:
    path = Path(work_dir) / CHECKPOINT_JSON
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FileFormatError(
            f"checkpoint {str(path)!r} cannot be read ({exc}); delete {str(work_dir)!r} and bake "
            f"without --resume"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise FileFormatError(
            f"checkpoint {str(path)!r} is not an OPD checkpoint of format {FORMAT}; delete "
            f"{str(work_dir)!r} and bake without --resume"
        )
    return data


def load_checkpoint(work_dir: Path, fingerprint: str) -> Checkpoint | None:
    """The committed checkpoint in ``work_dir``, or None if there is none.

    Raises
    ------
    FileFormatError
        The checkpoint belongs to a different scene or its state file is missing.
    """
    work_dir = Path(work_dir)
    data = _read_json(work_dir)
    if data is None:
        return None
    if data.get("fingerprint") != fingerprint:
        raise FileFormatError(
            f"the checkpoint in {str(work_dir)!r} was made for a different scene or different "
            f"settings; bake without --resume to start over"
        )
    state_path = work_dir / str(data.get("state"))
    if not state_path.is_file():
        raise FileFormatError(
            f"checkpoint state {str(state_path)!r} is missing; bake without --resume to start over"
        )
    return Checkpoint(int(data["frames_done"]), state_path, dict(data["streams"]), dict(data.get("extra", {})))
