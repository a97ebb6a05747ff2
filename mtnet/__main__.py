"""``python -m mtnet`` (and ``torchrun -m mtnet train ...``): the command line."""

from mtnet.cli import main

main()
