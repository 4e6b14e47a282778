"""carbc: behavioural cloning for Gymnasium CarRacing-v3 with TorchRL, tensordict and Hydra."""

from carbc.reports.sweep import register_resolvers

__version__ = "0.1.0"

register_resolvers()  # the Hydra configs name multirun job directories with it
