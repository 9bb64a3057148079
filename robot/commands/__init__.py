"""Command-line subcommands of the robot layer (see `app.cli.COMMANDS`)."""
