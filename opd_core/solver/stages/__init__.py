"""The solver's stages, one module each (see :mod:`.base` for the protocol)."""

from .base import Stage
from .damping import Damping
from .forces import ForceFields
from .fracture import Fracture
from .goals import Goals
from .pairs import PairContacts
from .pins import Pins
from .planes import PlaneContacts
from .plasticity import Plasticity
from .prediction import Prediction
from .rigid import RigidBodyContacts, RigidFit, RigidPoses
from .soft import SoftShapeMatching

__all__ = ["Stage", "Prediction", "ForceFields", "Pins", "SoftShapeMatching", "Goals", "PlaneContacts",
           "PairContacts", "RigidFit", "RigidBodyContacts", "RigidPoses", "Damping", "Plasticity",
           "Fracture"]
