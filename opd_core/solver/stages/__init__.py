"""The solver's stages, one module each (see :mod:`.base` for the protocol)."""

from .base import Stage
from .damping import Damping
from .fracture import Fracture
from .goals import Goals
from .pairs import PairContacts
from .pins import Pins
from .planes import PlaneContacts
from .prediction import Prediction
from .rigid import RigidBodyContacts, RigidFit, RigidPoses
from .soft import SoftShapeMatching

__all__ = ["Stage", "Prediction", "Pins", "SoftShapeMatching", "Goals", "PlaneContacts", "PairContacts",
           "RigidFit", "RigidBodyContacts", "RigidPoses", "Damping", "Fracture"]
