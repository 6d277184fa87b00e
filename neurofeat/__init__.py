"""neurofeat: event input, the E-S2Feat network, training, evaluation and the command line.

Built on the sibling packages ``neurons`` (spiking neurons) and ``energy`` (operation counting and
energy estimates). Dependencies point one way: ``neurofeat -> energy -> neurons``.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
