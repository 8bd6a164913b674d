from posetsearch.cli import main

main()
