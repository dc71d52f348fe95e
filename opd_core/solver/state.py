"""The time-varying state: positions, velocities, orientations, angular velocities.

Structure of arrays, float64, in the *input* order of the model (object k's particles are
``model.object_offsets[k]:model.object_offsets[k+1]`` in its graph's order):

=========  ======  ==================================================
``x``      (N, 3)  particle centres, m (world)
``v``      (N, 3)  velocities, m/s
``q``      (N, 4)  orientations, unit quaternions (w, x, y, z)
``omega``  (N, 3)  angular velocities, rad/s (world)
``time``   float   simulated time since the rest state, s
=========  ======  ==================================================

Bodies whose material flows (plasticity) add their rest shape, which changes during a bake:

==========  ======  ==================================================
``x_rest``  (N, 3)  rest positions, m (the model's rest frame); None = the model's
``q_rest``  (N, 4)  rest orientations (w, x, y, z); None with ``x_rest``
==========  ======  ==================================================

The state holds everything the next step needs (the solver keeps no hidden history), so a state
saved with :meth:`save` resumes bit-identically.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError

_FIELDS = ("x", "v", "q", "omega")


@dataclass(eq=False)
class State:
    x: np.ndarray
    v: np.ndarray
    q: np.ndarray
    omega: np.ndarray
    time: float = 0.0
    x_rest: np.ndarray | None = None
    q_rest: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.x).shape[0]
        for name, width in zip(_FIELDS, (3, 3, 4, 3)):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n, width):
                raise InputError(f"state: {name} has shape {arr.shape}, expected ({n}, {width})")
            setattr(self, name, arr)
        self.time = float(self.time)
        if (self.x_rest is None) != (self.q_rest is None):
            raise InputError("state: give both x_rest and q_rest (the flowed rest shape) or neither")
        if self.x_rest is not None:
            for name, width in (("x_rest", 3), ("q_rest", 4)):
                arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
                if arr.shape != (n, width):
                    raise InputError(f"state: {name} has shape {arr.shape}, expected ({n}, {width})")
                setattr(self, name, arr)

    @property
    def particle_count(self) -> int:
        return int(self.x.shape[0])

    @classmethod
    def rest(cls, model, velocity=None, angular_velocity=None) -> "State":
        """The rest state of ``model`` with per-object (K, 3) initial velocities (or None).

        An object's angular velocity ω spins it rigidly about its mass centre:
        v_i = v_k + ω_k × (x_i − c_k), ω_i = ω_k.
        """
        n, k_count = model.particle_count, model.object_count
        x = model.rest_positions()
        q = model.to_input_order(model.q_rest_s)
        v = np.zeros((n, 3))
        omega = np.zeros((n, 3))
        lin = np.zeros((k_count, 3)) if velocity is None else np.asarray(velocity, dtype=np.float64)
        ang = np.zeros((k_count, 3)) if angular_velocity is None else np.asarray(angular_velocity, dtype=np.float64)
        for name, arr in (("velocity", lin), ("angular_velocity", ang)):
            if arr.shape != (k_count, 3) or not np.all(np.isfinite(arr)):
                raise InputError(f"State.rest: {name} must be a finite ({k_count}, 3) array, got {arr.shape}")
        m = model.to_input_order(model.m_s)
        for k in range(k_count):
            sl = model.object_slice(k)
            c = (m[sl, None] * x[sl]).sum(0) / m[sl].sum()
            v[sl] = lin[k] + np.cross(ang[k], x[sl] - c)
            omega[sl] = ang[k]
        pinned = model.to_input_order(model.pinned_s)
        v[pinned] = 0.0
        omega[pinned] = 0.0
        return cls(x, v, q, omega, 0.0)

    def copy(self) -> "State":
        rest = (None, None) if self.x_rest is None else (self.x_rest.copy(), self.q_rest.copy())
        return State(self.x.copy(), self.v.copy(), self.q.copy(), self.omega.copy(), self.time, *rest)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an .npz checkpoint (no pickle)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rest = {} if self.x_rest is None else {"x_rest": self.x_rest, "q_rest": self.q_rest}
        np.savez(path, x=self.x, v=self.v, q=self.q, omega=self.omega, time=np.float64(self.time),
                 **rest)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "State":
        path = Path(path)
        if not path.is_file():
            raise FileFormatError(f"state file {str(path)!r} does not exist; check the path")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: np.array(data[k]) for k in _FIELDS}
                time = float(data["time"]) if "time" in data.files else 0.0
                for name in ("x_rest", "q_rest"):
                    if name in data.files:
                        arrays[name] = np.array(data[name])
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise FileFormatError(f"state file {str(path)!r} cannot be read ({exc})") from None
        try:
            return cls(**arrays, time=time)
        except InputError as exc:
            raise FileFormatError(f"state file {str(path)!r}: {exc}") from None
