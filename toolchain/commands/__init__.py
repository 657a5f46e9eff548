"""One module per `idtool` subcommand: argument parsing and printing only."""
