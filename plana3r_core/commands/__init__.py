"""Command modules of the `plana3r` CLI (see plana3r_cli.main.COMMANDS)."""
