"""The dashboard's subcommands: `serve`, `replay`, `rerun` (see docs/dashboard.md)."""
