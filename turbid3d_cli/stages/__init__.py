"""Stages: read inputs with `io`, compute with `core`, write outputs with provenance.

One module per subcommand. No click here: the command line is a thin adapter.
"""
