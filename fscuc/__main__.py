from fscuc.cli import main

main()
