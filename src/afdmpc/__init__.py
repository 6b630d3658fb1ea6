"""afdmpc: MPC with active model discrimination and fault detection.

An implementation of S. Cheong and I. R. Manchester, "Model Predictive Control Combined with
Model Discrimination and Fault Detection": a bank of models is fitted to the last
few samples (eqs. 2-3), the best fit gives the mode and a state estimate, and an output-feedback
MPC chooses the input, trading tracking against how distinguishable the models will be (eq. 13),
solved through a semidefinite relaxation (14) and randomisation (Algorithm 1).
"""

from .controller import Controller, Fallback, StepResult
from .discrimination import Discriminator, gamma_bound, gamma_matrix, pairs
from .errors import (
    AfdmpcError,
    ModelError,
    ProblemError,
    ScenarioError,
    SettingsError,
    SolverUnavailableError,
)
from .fdi import DecisionRule, DetectionMetrics, declared_modes, detection_metrics
from .identification import Identification, IdentificationSettings, Identifier, ball_constrained_lsq
from .models import (
    LTIModel,
    Mode,
    ModelBank,
    ModelFamily,
    NumericalWarning,
    from_continuous_ss,
    from_continuous_tf,
    from_control,
    from_discrete_ss,
    from_discrete_tf,
    from_scipy,
    pitch_actuator,
    pitch_actuator_family,
)
from .scenario import PlantPhase, Reference, Scenario, builtin_scenarios, load_scenario
from .settings import ControllerKind, ControllerSettings, SolveMethod
from .simulation import simulate
from .solvers.discrimination_solver import solve_discrimination
from .solvers.problem import DiscriminationProblem, DiscriminationResult, QuadraticTerms, SolveStatus
from .trajectory import Trajectory

__version__ = "0.1.0"

__all__ = [
    "AfdmpcError",
    "Controller",
    "ControllerKind",
    "ControllerSettings",
    "DecisionRule",
    "DetectionMetrics",
    "DiscriminationProblem",
    "DiscriminationResult",
    "Discriminator",
    "Fallback",
    "Identification",
    "IdentificationSettings",
    "Identifier",
    "LTIModel",
    "Mode",
    "ModelBank",
    "ModelError",
    "ModelFamily",
    "NumericalWarning",
    "PlantPhase",
    "ProblemError",
    "QuadraticTerms",
    "Reference",
    "Scenario",
    "ScenarioError",
    "SettingsError",
    "SolveMethod",
    "SolveStatus",
    "SolverUnavailableError",
    "StepResult",
    "Trajectory",
    "ball_constrained_lsq",
    "builtin_scenarios",
    "declared_modes",
    "detection_metrics",
    "from_continuous_ss",
    "from_continuous_tf",
    "from_control",
    "from_discrete_ss",
    "from_discrete_tf",
    "from_scipy",
    "gamma_bound",
    "gamma_matrix",
    "load_scenario",
    "pairs",
    "pitch_actuator",
    "pitch_actuator_family",
    "simulate",
    "solve_discrimination",
]
