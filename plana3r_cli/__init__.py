"""The `plana3r` command line, above every other package (`plana3r_core`, `service`, `worker`, `bench`...).

It is the one place that knows all of them: the command table in `plana3r_cli.main` names each
subcommand's module, imported only when that subcommand runs.  Nothing imports this package back.
"""
