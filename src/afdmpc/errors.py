"""The project's exceptions.

Every mistake a user can make in a constructor, a settings object or a scenario file raises a
subclass of :class:`AfdmpcError`, itself a :class:`ValueError`, with a message that names the
offending field and says what would be right.  Solver trouble inside the control loop never
raises: it is reported through statuses (see :mod:`afdmpc.controller`).
"""

from __future__ import annotations

__all__ = [
    "AfdmpcError",
    "ModelError",
    "SettingsError",
    "ScenarioError",
    "ProblemError",
    "SolverUnavailableError",
]


class AfdmpcError(ValueError):
    """Base class of every user-facing error of afdmpc."""


class ModelError(AfdmpcError):
    """A model, a model family or a bank is malformed (shapes, finiteness, H not invertible, ...)."""


class SettingsError(AfdmpcError):
    """A settings object holds an invalid value (bounds, horizons, radii, ...)."""


class ScenarioError(AfdmpcError):
    """A scenario file is malformed; the message starts with the key's path, e.g. ``plant.schedule[1].time``."""


class ProblemError(AfdmpcError):
    """The data of an optimisation problem are malformed (shapes, non-finite entries, asymmetry)."""


class SolverUnavailableError(AfdmpcError):
    """A requested solver backend is not installed (for example pyscipopt for ``method="global"``)."""
