"""``python -m gpsexp.report``: the ``gpsexp-report`` command."""
from gpsexp.report.cli import main

main()
