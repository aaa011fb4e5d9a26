from edgegrasp.cli import main

main()
