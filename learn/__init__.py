"""Offline training (PyTorch, the `train` extra); the daemon never imports this package."""
