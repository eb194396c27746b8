"""``python -m shields.conditions``: solve the design conditions (9)-(10) from the shell."""

from shields.conditions import main

raise SystemExit(main())
