"""carbc: behavioural cloning for Gymnasium CarRacing-v3 with TorchRL, tensordict and Hydra."""

__version__ = "0.1.0"
