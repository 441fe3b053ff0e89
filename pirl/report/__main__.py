"""``python -m pirl.report``: see :mod:`pirl.report.cli`."""

from pirl.report.cli import main

main()
