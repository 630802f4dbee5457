"""``python -m fireevac`` runs the command line."""

from fireevac.cli import main

raise SystemExit(main())
