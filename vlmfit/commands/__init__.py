"""One module per `vlmfit` subcommand (see :mod:`vlmfit.cli`)."""
