"""``python -m services.cli``: what the ``lmdpgn`` script runs (the services are started this way)."""

import sys

from services.cli.main import main

sys.exit(main())
