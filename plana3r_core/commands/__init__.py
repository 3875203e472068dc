"""Command modules of the `plana3r` CLI (see plana3r_core.cli.COMMANDS)."""
