from zentrack.cli.main import main

main()
