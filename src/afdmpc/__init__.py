"""afdmpc: MPC with active model discrimination and fault detection (Cheong and Manchester)."""

__version__ = "0.1.0"
