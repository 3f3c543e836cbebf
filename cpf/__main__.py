"""``python -m cpf``: the ``cpf`` command line."""
import sys

from cpf.cli import main

sys.exit(main())
