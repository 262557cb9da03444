"""``python -m arxfdi`` runs the command-line interface."""

from arxfdi.cli import main

main()
