"""The application: the command line, figures, the Meshcat viewer, sweeps and ``reproduce``."""
