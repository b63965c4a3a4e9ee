"""`python -m fmus.build --out DIR`: the Python FMUs (fmus/build/__init__.py)."""
import sys

from fmus.build import main

sys.exit(main())
