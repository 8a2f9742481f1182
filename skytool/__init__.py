"""skytool: a command-line batch toolchain for high-fidelity sky illumination."""

__version__ = "0.1.0"

__all__ = ["__version__"]
