"""``python -m snpid.cli`` = ``snpid`` (how the launcher starts the controller process)."""

from snpid.cli.app import main

main()
