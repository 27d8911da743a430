"""exolab's application layer: the `exolab` CLI and one recipe module per system."""

__version__ = "0.1.0"
