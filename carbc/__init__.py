"""carbc: behavioural cloning for Gymnasium CarRacing-v3 with TorchRL, tensordict and Hydra.

Importing the package loads nothing else: the entry points import what they use, and
:mod:`carbc.config` (which every one of them imports) registers the configs' resolvers.
"""

__version__ = "0.1.0"
