"""``python -m cpf``: the ``cpf`` command line."""
import sys

from cpf.cli import console

sys.exit(console())
