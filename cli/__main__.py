from zentrack.cli.entry import main

main()
