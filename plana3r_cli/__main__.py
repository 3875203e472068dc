"""`python -m plana3r_cli ...`: the `plana3r` command without its console script (e.g. no venv on PATH)."""

from plana3r_cli.main import main

raise SystemExit(main())
