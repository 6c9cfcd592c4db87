"""`python -m sim_backend ...` runs the simulate CLI."""

from .cli import main

raise SystemExit(main())
