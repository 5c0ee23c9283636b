"""One module per `vlmfit` subcommand (see :mod:`app.cli`)."""
