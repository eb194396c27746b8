"""``python -m shields.design``: solve the design conditions (9)-(10) from the shell."""

from shields.design import main

raise SystemExit(main())
