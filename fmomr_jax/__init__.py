"""fmomr_jax: a differentiable, vectorised JAX simulator of the predefined-time fuzzy neural
network controller for a Mecanum-wheeled omnidirectional mobile robot (Qin et al., Processes
2023, 11(1), 23).

Importing the package sets three process-wide defaults where the user has not chosen:
float64, one JAX CPU device per core, and JAX's persistent compilation cache.
``FMOMR_JAX_DEFAULTS=off`` is the one opt-out. What each does, what counts as the user's
choice, and why at import: :mod:`fmomr_jax.process` (``print(fmomr_jax.process.applied)``).
A process that compiles program after program frees them all before it reaches the kernel's
cap on memory mappings, and :func:`release_compiled` does so on demand:
:mod:`fmomr_jax.engine.programs`.
"""

from . import process  # noqa: E402

if not process.opted_out():
    process.apply_defaults()

from .config import Config, ConfigError, load_config  # noqa: E402
from .engine.axes import batch_axes  # noqa: E402
from .engine.batch import simulate_batch, simulate_initial_conditions  # noqa: E402
from .engine.closed_loop import LoopState, SimulationResult, System, make_system, simulate, step, tracking_error  # noqa: E402
from .engine.metrics import AXES, STATUS_NAMES, Status  # noqa: E402
from .engine.programs import release as release_compiled  # noqa: E402
from .errors import ComponentError  # noqa: E402
from .experiments.compare import compare  # noqa: E402
from .experiments.falsification import falsify  # noqa: E402
from .experiments.sweep import sweep  # noqa: E402
from .experiments.tuning import tune  # noqa: E402
from .model.actuator import OneSampleDelay  # noqa: E402
from .model.components import (  # noqa: E402
    Actuation,
    Actuator,
    Compensator,
    Disturbance,
    Estimator,
    InnerInputs,
    InnerLaw,
    OuterLaw,
    Plant,
    PlantInputs,
    Reference,
    Sensor,
    component,
    param,
    static,
)
from .model.controllers import LoopContext, PaperInner, PaperOuter, ProportionalOuter, SlidingModeInner  # noqa: E402
from .model.fuzzy import T1FNN  # noqa: E402
from .model.kalman import KalmanFilter  # noqa: E402
from .model.laws import (  # noqa: E402
    ExponentialFunction,
    FiniteTimeFunction,
    FixedTimeFunction,
    FixedTimeSupFunction,
    KappaExponentialFunction,
    KappaRationalFunction,
    PrescribedTimeFunction,
)
from .model.plant import DynamicPlant, KinematicPlant  # noqa: E402
from .model.predefined_time import ArctanFunction, PaperFunction, PaperPredefinedTime, PredefinedTimeFunction  # noqa: E402
from .params import Params, Settings, get_field, replace  # noqa: E402
from .registry import register  # noqa: E402
from .validation import check_params  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "AXES",
    "Actuation",
    "Actuator",
    "ArctanFunction",
    "Compensator",
    "ComponentError",
    "Config",
    "ConfigError",
    "Disturbance",
    "DynamicPlant",
    "Estimator",
    "ExponentialFunction",
    "FiniteTimeFunction",
    "FixedTimeFunction",
    "FixedTimeSupFunction",
    "InnerInputs",
    "InnerLaw",
    "KalmanFilter",
    "KappaExponentialFunction",
    "KappaRationalFunction",
    "PrescribedTimeFunction",
    "KinematicPlant",
    "LoopContext",
    "LoopState",
    "OneSampleDelay",
    "OuterLaw",
    "PaperFunction",
    "PaperPredefinedTime",
    "PaperInner",
    "PaperOuter",
    "Params",
    "Plant",
    "PlantInputs",
    "PredefinedTimeFunction",
    "Reference",
    "ProportionalOuter",
    "STATUS_NAMES",
    "Sensor",
    "Settings",
    "SimulationResult",
    "SlidingModeInner",
    "Status",
    "System",
    "T1FNN",
    "batch_axes",
    "check_params",
    "compare",
    "component",
    "falsify",
    "get_field",
    "load_config",
    "make_system",
    "param",
    "register",
    "release_compiled",
    "replace",
    "simulate",
    "simulate_batch",
    "simulate_initial_conditions",
    "static",
    "step",
    "sweep",
    "tracking_error",
    "tune",
]
