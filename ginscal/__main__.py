"""``python -m ginscal`` is the ``ginscal`` command."""
from ginscal.orchestrator.cli import main

raise SystemExit(main())
