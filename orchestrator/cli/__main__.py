"""`python -m orchestrator.cli ...`: the same as `usv-cosim ...`."""
import sys

from orchestrator.cli import main

sys.exit(main())
