"""``python -m tpmp`` runs the command line."""

from tpmp.cli import main

raise SystemExit(main())
