"""``python -m tailsitter_opt`` runs the command line."""
import sys

from tailsitter_opt.cli import main

sys.exit(main())
