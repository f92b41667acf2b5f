from occplan_cli.app import main

main()
