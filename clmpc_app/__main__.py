"""``python -m clmpc_app`` is the ``clmpc`` command."""

from .cli import main

raise SystemExit(main())
