"""afdmpc: MPC with active model discrimination and fault detection.

An implementation of S. Cheong and I. R. Manchester, "Model Predictive Control Combined with
Model Discrimination and Fault Detection": a bank of models is fitted to the last
few samples (eqs. 2-3), the best fit gives the mode and a state estimate, and an output-feedback
MPC chooses the input, trading tracking against how distinguishable the models will be (eq. 13),
solved through a semidefinite relaxation (14) and randomisation (Algorithm 1).
"""

from .controller import Controller, DiscriminationSolver, Fallback, StepResult, StepTimings
from .diagnosis import Diagnoser, Diagnosis, DiagnosisSettings, DiagnosisTrace, diagnose
from .discrimination import Discriminator, gamma_bound, gamma_matrix, pairs
from .errors import (
    AfdmpcError,
    MissingExtraError,
    ModelError,
    ProblemError,
    ScenarioError,
    SettingsError,
    SolverUnavailableError,
)
from .excitation import ExcitationScheduler, ambiguity, excitation_weight, pair_plausibility
from .fdi import (
    DecisionRule,
    DetectionMetrics,
    SwitchMetrics,
    declared_modes,
    default_rule,
    detection_metrics,
    switch_metrics,
)
from .identification import Identification, IdentificationSettings, Identifier, ball_constrained_lsq
from .models import (
    LTIModel,
    Mode,
    ModelBank,
    ModelFamily,
    NumericalWarning,
    carry_state,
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
from .settings import (
    DEFAULT_TIME_BUDGET_MS,
    MAX_DRAWS,
    MAX_HORIZON,
    MAX_WINDOW,
    RHO_J_AUTO,
    BranchBoundMode,
    ControllerKind,
    ControllerSettings,
    DiscriminationSettings,
    DitherKind,
    DitherSettings,
    OutputBounds,
    SDPSolver,
    SolveMethod,
    SolverSettings,
    VDForm,
)
from .simulation import simulate
from .solvers.branch_bound import BranchBoundResult, BranchBoundSettings, branch_and_bound
from .solvers.discrimination_solver import WorkingSetMemory, solve_discrimination
from .solvers.multistart import MultiStartResult, multi_start
from .solvers.problem import (
    DiscriminationProblem,
    DiscriminationResult,
    QuadraticTerms,
    SolverInfo,
    SolveStatus,
    SolveTimings,
)
from .solvers.qp import TrackingQPSolver
from .trajectory import Trajectory

__version__ = "0.1.0"

#: Plotting helpers, imported on first use (matplotlib is the optional ``plots`` extra).
_PLOTTING = ("plot_trajectory", "plot_comparison", "plot_feasibility", "plot_accuracy_vs_noise",
             "plot_delay_vs_noise", "plot_tradeoff", "plot_delay_distribution")


def __getattr__(name: str):
    if name in _PLOTTING:
        from . import plotting

        return getattr(plotting, name)
    raise AttributeError(f"module 'afdmpc' has no attribute {name!r}")


__all__ = [
    "AfdmpcError",
    "ambiguity",
    "ball_constrained_lsq",
    "branch_and_bound",
    "multi_start",
    "MultiStartResult",
    "WorkingSetMemory",
    "BranchBoundMode",
    "BranchBoundResult",
    "BranchBoundSettings",
    "builtin_scenarios",
    "carry_state",
    "Controller",
    "ControllerKind",
    "ControllerSettings",
    "DecisionRule",
    "declared_modes",
    "default_rule",
    "DEFAULT_TIME_BUDGET_MS",
    "detection_metrics",
    "DetectionMetrics",
    "diagnose",
    "Diagnoser",
    "Diagnosis",
    "DiagnosisSettings",
    "DiagnosisTrace",
    "DiscriminationProblem",
    "DiscriminationResult",
    "DiscriminationSettings",
    "DiscriminationSolver",
    "Discriminator",
    "DitherKind",
    "DitherSettings",
    "excitation_weight",
    "ExcitationScheduler",
    "Fallback",
    "from_continuous_ss",
    "from_continuous_tf",
    "from_control",
    "from_discrete_ss",
    "from_discrete_tf",
    "from_scipy",
    "gamma_bound",
    "gamma_matrix",
    "Identification",
    "IdentificationSettings",
    "Identifier",
    "load_scenario",
    "LTIModel",
    "MAX_DRAWS",
    "MAX_HORIZON",
    "MAX_WINDOW",
    "MissingExtraError",
    "Mode",
    "ModelBank",
    "ModelError",
    "ModelFamily",
    "NumericalWarning",
    "OutputBounds",
    "pair_plausibility",
    "pairs",
    "pitch_actuator",
    "pitch_actuator_family",
    "PlantPhase",
    "plot_accuracy_vs_noise",
    "plot_comparison",
    "plot_delay_distribution",
    "plot_delay_vs_noise",
    "plot_feasibility",
    "plot_tradeoff",
    "plot_trajectory",
    "ProblemError",
    "QuadraticTerms",
    "Reference",
    "RHO_J_AUTO",
    "Scenario",
    "ScenarioError",
    "SDPSolver",
    "SettingsError",
    "simulate",
    "solve_discrimination",
    "SolveMethod",
    "SolverInfo",
    "SolverSettings",
    "SolverUnavailableError",
    "SolveStatus",
    "SolveTimings",
    "StepResult",
    "StepTimings",
    "switch_metrics",
    "SwitchMetrics",
    "TrackingQPSolver",
    "Trajectory",
    "VDForm",
]
