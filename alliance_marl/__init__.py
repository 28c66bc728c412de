"""alliance_marl: ALLIANCE multi-robot task allocation in a PettingZoo apple orchard."""

__version__ = "0.1.0"
