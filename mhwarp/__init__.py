"""mhwarp: 2D DEM of sand cemented by methane hydrate, on NVIDIA Warp (CPU and CUDA).

SI units throughout, 2D quantities per metre of thickness; normal forces compression
positive. See README.md and docs in the repository.
"""

from .physics.bonds import CEMENT, Bonds, Calibration, beta_for_saturation, bond_properties, envelope
from .errors import NonFiniteStateError, SceneError, StabilityError
from .physics.hydrate import HydrateState
from .physics.laws import ContactLaw, CoulombTangential, LinearNormal, RollingResistance
from .scene import LinearContact, Scene, Walls
from .io.triggers import AnyOf, Increment, OnEvent, Periodic
from .io.writers import CheckpointWriter, ResultsWriter, VTKWriter, Writer, standard_writers
from .simulation import Simulation
from .engine.timestep import critical_time_step
from .version import __version__

__all__ = ["Scene", "LinearContact", "ContactLaw", "LinearNormal", "CoulombTangential", "RollingResistance",
           "Walls", "standard_writers", "Writer", "VTKWriter", "ResultsWriter", "CheckpointWriter", "Periodic",
           "OnEvent", "Increment", "AnyOf", "Simulation", "critical_time_step", "Bonds",
           "Calibration", "CEMENT", "HydrateState", "beta_for_saturation", "bond_properties",
           "envelope", "SceneError", "StabilityError", "NonFiniteStateError", "__version__"]
