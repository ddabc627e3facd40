"""The extensor mechanism (the patella, the patellar tendon, the quadriceps), docs/patellofemoral.md.

:mod:`.parts` holds the patellofemoral physics as CasADi expressions (the quasi-static curves' and the dynamic model's),
:mod:`.geometry` its numbers from OpenSim JAM's lenhart2015 knee in the paper's frames, and :mod:`.extension` the
quasi-static extension curves at held flexions.
"""

from .extension import ExtensionModel, ExtensionPoint, ExtensionResult, extension_curve
from .geometry import LENHART2015, PatellaGeometry, Profile
from .parts import PatellofemoralParts, parts

__all__ = ["LENHART2015", "ExtensionModel", "ExtensionPoint", "ExtensionResult", "PatellaGeometry",
           "PatellofemoralParts", "Profile", "extension_curve", "parts"]
