"""fmomr_jax: a differentiable, vectorised JAX simulator of the predefined-time fuzzy neural
network controller for a Mecanum-wheeled omnidirectional mobile robot (Qin et al., Processes
2023, 11(1), 23).

float64 is the default (the controller's exponentials need it): importing the package turns on
``jax_enable_x64``. ``settings.dtype = "float32"`` runs the loop in single precision.
It also asks JAX for one CPU device per core (unless you chose a count; ``JAX_NUM_CPU_DEVICES=1``
keeps one), so that batches run on every core: :mod:`fmomr_jax.engine.devices`. And it turns on JAX's
persistent compilation cache in the user's cache directory (``FMOMR_JAX_CACHE_DIR=off`` keeps it
off; a cache the user chose for JAX is kept): :mod:`fmomr_jax.engine.cache`. A process that
compiles program after program frees them all before it reaches the kernel's cap on memory
mappings, and :func:`release_compiled` does so on demand: :mod:`fmomr_jax.engine.programs`.
"""

import jax

jax.config.update("jax_enable_x64", True)

from .moved import install as _install_moved_names  # noqa: E402

_install_moved_names()  # the modules' names before the layered layout: fmomr_jax/moved.py

from .engine.devices import use_cpu_cores  # noqa: E402

use_cpu_cores()

from .engine.cache import use_default_cache  # noqa: E402

use_default_cache()  # JAX's persistent compilation cache in the user's cache directory: fmomr_jax/engine/cache.py

from .config import Config, ConfigError, load_config  # noqa: E402
from .engine.batch import batch_axes, simulate_batch, simulate_initial_conditions  # noqa: E402
from .engine.closed_loop import LoopState, SimulationResult, System, make_system, simulate, step, tracking_error  # noqa: E402
from .engine.metrics import AXES, STATUS_NAMES, Status  # noqa: E402
from .engine.programs import release as release_compiled  # noqa: E402
from .experiments.falsification import falsify  # noqa: E402
from .experiments.sweep import sweep  # noqa: E402
from .experiments.tuning import tune  # noqa: E402
from .model.components import (  # noqa: E402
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
from .model.plant import DynamicPlant, KinematicPlant  # noqa: E402
from .model.predefined_time import ArctanFunction, PaperFunction, PaperPredefinedTime, PredefinedTimeFunction  # noqa: E402
from .params import Params, Settings, get_field, replace  # noqa: E402
from .registry import register  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "AXES",
    "ArctanFunction",
    "Compensator",
    "Config",
    "ConfigError",
    "Disturbance",
    "DynamicPlant",
    "Estimator",
    "InnerInputs",
    "InnerLaw",
    "KalmanFilter",
    "KinematicPlant",
    "LoopContext",
    "LoopState",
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
