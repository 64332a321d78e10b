"""Environments: TorchRL envs from a Gymnasium id, vectorised in one process, and the MiniGrid rooms."""
