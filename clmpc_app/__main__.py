"""``python -m clmpc_app`` is the ``clmpc`` command."""

from .cli.main import main

raise SystemExit(main())
