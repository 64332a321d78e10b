"""trl_unlearn: make a trained RL agent unlearn a behaviour in a region of its state space."""

__version__ = "0.1.0"
