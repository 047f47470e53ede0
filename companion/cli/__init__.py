"""The ``companion`` command line (``main``) and its flight commands (``flight``: run, demo)."""
